"""Set and get another node's parameters through its parameter services (what ``ros2 param set`` calls)."""
from __future__ import annotations

import rclpy
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.parameter import Parameter


def _msg(name: str, value) -> ParameterMsg:
    return Parameter(name, value=value).to_parameter_msg()


class ParamClient:
    """Async-friendly client: ``set_async`` returns a future; ``set`` spins ``node`` until done."""

    def __init__(self, node, target: str):
        self.node = node
        target = "/" + target.lstrip("/")
        self.set_cli = node.create_client(SetParameters, f"{target}/set_parameters")
        self.get_cli = node.create_client(GetParameters, f"{target}/get_parameters")

    def wait(self, timeout_s: float = 10.0) -> bool:
        return self.set_cli.wait_for_service(timeout_sec=timeout_s) and self.get_cli.wait_for_service(timeout_sec=timeout_s)

    def set_async(self, values: dict):
        req = SetParameters.Request()
        req.parameters = [_msg(k, v) for k, v in values.items()]
        return self.set_cli.call_async(req)

    def set(self, values: dict, timeout_s: float = 10.0) -> list[tuple[bool, str]]:
        fut = self.set_async(values)
        rclpy.spin_until_future_complete(self.node, fut, timeout_sec=timeout_s)
        if not fut.done():
            raise TimeoutError(f"no answer from {self.set_cli.srv_name}")
        return [(r.successful, r.reason) for r in fut.result().results]

    def get(self, names, timeout_s: float = 10.0) -> dict:
        req = GetParameters.Request()
        req.names = list(names)
        fut = self.get_cli.call_async(req)
        rclpy.spin_until_future_complete(self.node, fut, timeout_sec=timeout_s)
        if not fut.done():
            raise TimeoutError(f"no answer from {self.get_cli.srv_name}")
        return {n: Parameter.from_parameter_msg(ParameterMsg(name=n, value=v)).value
                for n, v in zip(names, fut.result().values)}
