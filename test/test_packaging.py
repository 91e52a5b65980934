"""Packaging checks: package.xml, setup.py/setup.cfg, a colcon build, the launch file."""

import ast
import configparser
import importlib.metadata
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = 'piezo_control'

NODE_EXECUTABLES = ['trajectory', 'feedforward', 'feedback', 'plant', 'recorder']
CONSOLE_SCRIPTS = {
    'trajectory': 'piezo_control.ros.nodes.trajectory_node:main',
    'feedforward': 'piezo_control.ros.nodes.feedforward_node:main',
    'feedback': 'piezo_control.ros.nodes.feedback_node:main',
    'plant': 'piezo_control.ros.nodes.plant_node:main',
    'recorder': 'piezo_control.ros.nodes.recorder_node:main',
    'piezo-launch': 'piezo_control.ros.launcher:main',
    'piezo-sim': 'piezo_control.tools.sim_cli:main',
    'piezo-bench': 'piezo_control.ros.bench:main',
    'piezo-identify': 'piezo_control.tools.identification.cli:main',
    'piezo-analyze': 'piezo_control.tools.analysis.cli:main',
    'piezo-replay': 'piezo_control.ros.replay:main',
    'piezo-diagnose': 'piezo_control.tools.diagnose.cli:main',
    'piezo-recover': 'piezo_control.tools.recover:main',
    'piezo-synthesize': 'piezo_control.tools.synthesis:main',
}
EXEC_DEPENDS = {
    'rclpy', 'std_msgs', 'rosgraph_msgs', 'rcl_interfaces',
    'python3-numpy', 'python3-scipy', 'python3-yaml', 'python3-matplotlib',
    'launch', 'launch_ros',
}
EMAIL = re.compile(r'^[^@\s]+@[^@\s]+\.[A-Za-z]{2,}$')
COPY_IGNORE = shutil.ignore_patterns(
    '.git', '.venv', 'build', 'install', 'log', 'runs', '*.egg-info',
    '__pycache__', '.pytest_cache')


def _setup_py_console_scripts():
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == 'CONSOLE_SCRIPTS' for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError('setup.py has no module-level CONSOLE_SCRIPTS list')


def _parse_entry(entry):
    name, _, target = entry.partition('=')
    return name.strip(), target.strip()


def test_package_xml():
    root = ET.parse(ROOT / 'package.xml').getroot()
    assert root.tag == 'package'
    assert root.get('format') == '3'
    assert root.findtext('name') == PACKAGE
    assert root.findtext('version') == '0.1.0'
    assert (root.findtext('description') or '').strip()
    assert root.findtext('license') == 'Apache-2.0'
    maintainers = root.findall('maintainer')
    assert maintainers and all(EMAIL.match(m.get('email', '')) for m in maintainers)
    assert all((m.text or '').strip() for m in maintainers)
    exec_depends = {e.text.strip() for e in root.findall('exec_depend')}
    assert EXEC_DEPENDS <= exec_depends, EXEC_DEPENDS - exec_depends
    assert 'python3-pytest' in {e.text.strip() for e in root.findall('test_depend')}
    assert root.findtext('export/build_type') == 'ament_python'


def test_setup_py_console_scripts():
    entries = dict(_parse_entry(e) for e in _setup_py_console_scripts())
    assert entries == CONSOLE_SCRIPTS


def test_setup_cfg_script_dirs_follow_ros_layout():
    cfg = configparser.ConfigParser(interpolation=None)
    cfg.read(ROOT / 'setup.cfg')
    assert cfg.get('develop', 'script_dir') == '$base/lib/' + PACKAGE
    assert cfg.get('install', 'install_scripts') == '$base/lib/' + PACKAGE


def test_console_scripts_installed_in_venv_bin():
    """The project venv (pip install -e .) puts every command in <venv>/bin, not lib/piezo_control."""
    try:
        dist = importlib.metadata.distribution(PACKAGE)
    except importlib.metadata.PackageNotFoundError:
        pytest.skip(f'{PACKAGE} is not installed in {sys.prefix} (run make venv)')
    eps = {ep.name: ep.value for ep in dist.entry_points if ep.group == 'console_scripts'}
    assert eps == CONSOLE_SCRIPTS
    scripts = Path(sysconfig.get_path('scripts'))
    missing = [n for n in CONSOLE_SCRIPTS if not os.access(scripts / n, os.X_OK)]
    assert not missing, f'not executable in {scripts}: {missing}'


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    """colcon build of a copy of this package; returns install/piezo_control."""
    ws = tmp_path_factory.mktemp('colcon_ws')
    shutil.copytree(ROOT, ws / 'src' / PACKAGE, ignore=COPY_IGNORE, symlinks=True)
    env = dict(os.environ)
    env.update(COLCON_LOG_PATH=str(ws / 'log'), COLCON_HOME=str(ws / 'colcon_home'))
    for var in ('COLCON_PREFIX_PATH', 'COLCON_DEFAULTS_FILE'):
        env.pop(var, None)
    cmd = [sys.executable, '-m', 'colcon', 'build', '--base-paths', 'src',
           '--event-handlers', 'console_direct-', 'console_start_end-']
    proc = subprocess.run(cmd, cwd=ws, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f'colcon build failed:\n{proc.stdout}\n{proc.stderr}'
    return ws / 'install' / PACKAGE


@pytest.mark.timeout(120)
def test_colcon_build_installs_ros_layout(colcon_install):
    lib = colcon_install / 'lib' / PACKAGE
    missing = [n for n in NODE_EXECUTABLES if not os.access(lib / n, os.X_OK)]
    assert not missing, f'not executable in {lib}: {missing}'
    share = colcon_install / 'share' / PACKAGE
    assert (share / 'package.xml').is_file()
    assert sorted(p.name for p in (share / 'config').glob('*.yaml'))
    # a model file's sidecars are installed beside it (seed 002's Preisach arrays)
    assert {p.name for p in (ROOT / 'config').glob('*.npz')} <= {p.name for p in (share / 'config').glob('*.npz')}
    assert (share / 'launch' / 'piezo.launch.py').is_file()
    marker = colcon_install / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    assert marker.is_file()
    site = colcon_install / 'lib' / f'python{sys.version_info[0]}.{sys.version_info[1]}' / 'site-packages'
    for pkg in ('piezo_control', 'piezo_control/core', 'piezo_control/tools', 'piezo_control/ros'):
        assert (site / pkg / '__init__.py').is_file(), f'{pkg} not installed'
    assert not (site / 'test').exists()


@pytest.mark.timeout(120)
def test_launch_file_starts_five_nodes(request, monkeypatch):
    pytest.importorskip('launch_ros')
    from launch_ros.actions import Node

    install = request.getfixturevalue('colcon_install')
    monkeypatch.setenv('AMENT_PREFIX_PATH', os.pathsep.join(
        p for p in (str(install), os.environ.get('AMENT_PREFIX_PATH')) if p))
    path = ROOT / 'launch' / 'piezo.launch.py'
    spec = importlib.util.spec_from_file_location('piezo_launch', path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    ld = module.generate_launch_description()
    nodes = [e for e in ld.entities if isinstance(e, Node)]
    assert len(nodes) == 5
