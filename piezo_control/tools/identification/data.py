"""Recorded data for identification: CSV / headerless numeric text (.dat) / .npy / .npz / rosbag2.

Every loader returns a ``Record`` (t [s], u [V], d [µm], optional U [V], fs [Hz]) or raises
``DataError`` with one line that names the problem (missing column and the ones available, NaN/inf
count and first sample, too few samples, a time column that is not uniform or disagrees with
``--sample-rate``, an input that does not move).

Sample convention (the recorder's and the offline engine's): d[k] and U[k] are read at tick k, before
u[k] is applied, so d[k] responds to u[0..k-1] (one sample of delay, as on a DAQ; the yan9a P-885
data's "sensor lags by 1 sample" is the same convention).

Column selection (``--time/--input/--output/--amplified``): a name from the header row, or a 1-based
column number.  A text file whose first line is all numbers has no header: columns are then named by
number only (``--input 1 --output 5 --sample-rate 200`` for yan9a's Model_Vi_Do.dat).  Delimiters:
comma, tab, semicolon or whitespace (from the first line).  ``.npz``: the array names are the column
names; ``.npy``: a 2-D array (samples x columns), columns by number.  A bag directory (or .mcap):
topics, default ``/piezo/u``, ``/piezo/displacement`` and, when present, ``/piezo/amplified_voltage``;
the sample rate comes from the stamps.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from piezo_control.core.modelfile import LENGTH_UM
from piezo_control.tools.bag import BagError, bag_info, read_bag

MIN_SAMPLES = 50

CSV_DEFAULTS = {"time": "t", "input": "u", "output": "d", "amplified": "U"}
BAG_DEFAULTS = {"input": "/piezo/u", "output": "/piezo/displacement", "amplified": "/piezo/amplified_voltage"}

INPUT_UNITS = {"V": 1.0, "mV": 1e-3, "kV": 1e3}
OUTPUT_UNITS = {"um": 1.0, "µm": 1.0, **{k: v for k, v in LENGTH_UM.items() if k != "um"}}   # µm per unit


class DataError(ValueError):
    """A recording that cannot be used; the message is one line for the user."""


@dataclass
class Record:
    t: np.ndarray
    u: np.ndarray
    d: np.ndarray
    fs: float
    U: np.ndarray | None = None
    source: str = "data"
    columns: dict = field(default_factory=dict)   # role -> column/topic actually used

    @property
    def n(self) -> int:
        return len(self.u)

    @property
    def duration_s(self) -> float:
        return self.n / self.fs


@dataclass
class Columns:
    """What the command line asked for (None: the format's default)."""

    time: str | None = None
    input: str | None = None
    output: str | None = None
    amplified: str | None = None        # "none": ignore a U column even if present
    sample_rate: float | None = None
    input_unit: str = "V"
    output_unit: str = "um"


# --- text / numpy tables ------------------------------------------------------------------------

def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _delimiter(line: str):
    for d in (",", "\t", ";"):
        if d in line:
            return d
    return None     # whitespace


def _read_text_table(path: Path) -> tuple[list[str] | None, np.ndarray]:
    try:
        with open(path, encoding="utf-8-sig") as f:
            first = ""
            for first in f:
                if first.strip() and not first.lstrip().startswith("#"):
                    break
    except UnicodeDecodeError:
        raise DataError(f"{path}: not a text file (expected CSV/.dat, .npy/.npz or a bag)") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror})") from None
    if not first.strip():
        raise DataError(f"{path}: empty file")
    delim = _delimiter(first)
    cells = [c.strip() for c in (first.split(delim) if delim else first.split())]
    header = None if all(_is_number(c) for c in cells if c) else cells
    if header is not None and len(set(header)) != len(header):
        raise DataError(f"{path}: duplicate column names in the header ({', '.join(header)})")
    try:
        data = np.loadtxt(path, delimiter=delim, skiprows=1 if header else 0, comments="#", dtype=float,
                          encoding="utf-8-sig", ndmin=2)
    except ValueError as exc:
        msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else "bad row"
        raise DataError(f"{path}: rows of unequal length or non-numeric cells ({msg})") from None
    ncol = len(header) if header else len(cells)
    if data.shape[1] != ncol:
        raise DataError(f"{path}: {data.shape[1]} columns in the data but {ncol} in the first line")
    return header, data


def _table_columns(path: Path) -> tuple[list[str] | None, dict]:
    """(header or None, {name or number-as-string: column array})."""
    suffix = path.suffix.lower()
    if suffix == ".npz":
        try:
            z = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise DataError(f"{path}: cannot read as .npz ({exc})") from None
        cols = {}
        for k in z.files:
            a = np.asarray(z[k])
            if a.ndim != 1:
                raise DataError(f"{path}: array '{k}' has shape {a.shape}; expected 1-D columns")
            cols[k] = a.astype(float)
        return list(cols), cols
    if suffix == ".npy":
        try:
            a = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise DataError(f"{path}: cannot read as .npy ({exc})") from None
        if a.ndim != 2:
            raise DataError(f"{path}: array of shape {a.shape}; expected 2-D (samples x columns)")
        a = a.astype(float)
        return None, {str(i + 1): a[:, i] for i in range(a.shape[1])}
    header, data = _read_text_table(path)
    if header:
        return header, {h: data[:, i] for i, h in enumerate(header)}
    return None, {str(i + 1): data[:, i] for i in range(data.shape[1])}


def _pick(path, header, cols: dict, role: str, want: str | None, default: str | None, required: bool):
    """Column for ``role``; returns (name, array) or (None, None) when optional and absent."""
    names = header if header else None
    if want is None:
        if names is None:
            if required:
                raise DataError(f"{path}: no header row, so there is no default {role} column; give "
                                f"--{role} as a column number (1..{len(cols)})")
            return None, None
        if default in cols:
            return default, cols[default]
        if required:
            raise DataError(f"{path}: no {role} column '{default}' (columns: {', '.join(names)}; "
                            f"choose one with --{role})")
        return None, None
    if want.lower() == "none" and role == "amplified":
        return None, None
    if names is not None and want in cols:
        return want, cols[want]
    if want.isdigit():
        i = int(want)
        keys = list(cols)
        if 1 <= i <= len(keys):
            return (keys[i - 1] if names else want), cols[keys[i - 1]]
        raise DataError(f"{path}: --{role} {want}: columns are numbered 1..{len(keys)}")
    if names is None:
        raise DataError(f"{path}: no header row: name the {role} column by number (1..{len(cols)}), not '{want}'")
    raise DataError(f"{path}: no {role} column '{want}' (columns: {', '.join(names)})")


def _from_table(path: Path, c: Columns) -> Record:
    header, cols = _table_columns(path)
    used = {}
    tname, t = _pick(path, header, cols, "time", c.time, CSV_DEFAULTS["time"], required=False)
    if c.time is not None and t is None:
        raise DataError(f"{path}: no time column '{c.time}'")
    uname, u = _pick(path, header, cols, "input", c.input, CSV_DEFAULTS["input"], required=True)
    dname, d = _pick(path, header, cols, "output", c.output, CSV_DEFAULTS["output"], required=True)
    Uname, U = _pick(path, header, cols, "amplified", c.amplified, CSV_DEFAULTS["amplified"], required=c.amplified not in (None, "none"))
    for role, name in (("time", tname), ("input", uname), ("output", dname), ("amplified", Uname)):
        if name is not None:
            used[role] = name
    if len({k for k in (uname, dname, Uname) if k is not None}) != len([k for k in (uname, dname, Uname) if k is not None]):
        raise DataError(f"{path}: the same column is given for two roles ({used})")
    return _finish(path, t, u, d, U, c, used, "time column")


# --- bags ---------------------------------------------------------------------------------------

def _from_bag(path: Path, c: Columns) -> Record:
    try:
        info = bag_info(path)
    except BagError as exc:
        raise DataError(str(exc)) from None
    topics = info["topics"]
    if c.time is not None:
        raise DataError(f"{path}: --time does not apply to a bag (times are the message stamps)")
    want = {"input": c.input or BAG_DEFAULTS["input"], "output": c.output or BAG_DEFAULTS["output"]}
    amp = c.amplified
    if amp is None:
        if BAG_DEFAULTS["amplified"] in topics:
            want["amplified"] = BAG_DEFAULTS["amplified"]
    elif amp.lower() != "none":
        want["amplified"] = amp
    for role, topic in want.items():
        if topic not in topics:
            raise DataError(f"{path}: no {role} topic '{topic}' (topics: {', '.join(sorted(topics)) or 'none'}; "
                            f"choose one with --{role})")
    try:
        series = read_bag(path, sorted(set(want.values())))
    except BagError as exc:
        raise DataError(str(exc)) from None
    for role, topic in want.items():
        if series[topic].values.dtype == object:
            raise DataError(f"{path}: topic '{topic}' is not std_msgs/msg/Float64")
    # pair the samples by stamp (the recorder stamps every topic of a sample alike)
    t_ns = series[want["input"]].t_ns
    for topic in want.values():
        s = series[topic]
        if not (len(s) == len(t_ns) and np.array_equal(s.t_ns, t_ns)):
            t_ns = np.intersect1d(t_ns, s.t_ns)
    n_in = len(series[want["input"]])
    if len(t_ns) < 0.9 * n_in:
        raise DataError(f"{path}: the topics share only {len(t_ns)} of {n_in} stamps; cannot pair the samples")
    arrays = {}
    for role, topic in want.items():
        s = series[topic]
        if len(s) == len(t_ns) and np.array_equal(s.t_ns, t_ns):
            arrays[role] = s.values
        else:
            _, idx, _ = np.intersect1d(s.t_ns, t_ns, return_indices=True)
            arrays[role] = s.values[idx]
    t = (t_ns - (t_ns[0] if len(t_ns) else 0)) * 1e-9
    c2 = Columns(sample_rate=c.sample_rate)        # bag signals are in the package's units (V, µm)
    return _finish(path, t, arrays["input"], arrays["output"], arrays.get("amplified"), c2, want, "bag stamps")


# --- common checks ------------------------------------------------------------------------------

def _check_finite(path, name, x):
    bad = ~np.isfinite(x)
    if bad.any():
        i = int(np.argmax(bad))
        raise DataError(f"{path}: column '{name}' has {int(bad.sum())} NaN/inf value(s) (first at sample {i})")


def _finish(path, t, u, d, U, c: Columns, used: dict, tsource: str) -> Record:
    if c.input_unit not in INPUT_UNITS:
        raise DataError(f"unknown input unit '{c.input_unit}' (known: {', '.join(INPUT_UNITS)})")
    if c.output_unit not in OUTPUT_UNITS:
        raise DataError(f"unknown output unit '{c.output_unit}' (known: {', '.join(OUTPUT_UNITS)})")
    u = np.asarray(u, dtype=float) * INPUT_UNITS[c.input_unit]
    d = np.asarray(d, dtype=float) * OUTPUT_UNITS[c.output_unit]
    U = None if U is None else np.asarray(U, dtype=float)   # amplified voltage: always V
    n = len(u)
    if n < MIN_SAMPLES:
        raise DataError(f"{path}: too few samples ({n}; at least {MIN_SAMPLES} needed)")
    for role, x in (("input", u), ("output", d), ("amplified", U)):
        if x is not None:
            _check_finite(path, used.get(role, role), x)
    fs = c.sample_rate
    if fs is not None and (not math.isfinite(fs) or fs <= 0):
        raise DataError(f"--sample-rate must be a positive number (got {fs})")
    if t is not None:
        t = np.asarray(t, dtype=float)
        _check_finite(path, used.get("time", "time"), t)
        dt = np.diff(t)
        if np.any(dt <= 0):
            i = int(np.argmax(dt <= 0))
            raise DataError(f"{path}: {tsource} is not increasing (at sample {i + 1})")
        med = float(np.median(dt))
        if np.max(np.abs(dt - med)) > 0.01 * med + 1e-12:
            raise DataError(f"{path}: {tsource} is not uniformly sampled (steps from {dt.min():.6g} to {dt.max():.6g} s); "
                            "resample the record first")
        fs_t = 1.0 / med
        if fs is not None and abs(fs_t - fs) > 1e-3 * fs:
            raise DataError(f"{path}: --sample-rate {fs:g} Hz does not match the {tsource} (1/dt = {fs_t:.6g} Hz)")
        if fs is None:
            fs = float(round(fs_t)) if abs(fs_t - round(fs_t)) < 1e-6 * fs_t else fs_t
        t = t - t[0]
    else:
        if fs is None:
            raise DataError(f"{path}: no time column and no --sample-rate (give one of them)")
        t = np.arange(n) / fs
    rec = Record(t=t, u=u, d=d, U=U, fs=float(fs), source=str(path), columns=used)
    span = float(np.ptp(u))
    if span <= 1e-9 * max(1.0, float(np.max(np.abs(u)))):
        raise DataError(f"{path}: input '{used.get('input', 'u')}' is constant ({u[0]:g} V): it does not excite the model")
    if float(np.ptp(d)) == 0.0:
        raise DataError(f"{path}: output '{used.get('output', 'd')}' is constant ({d[0]:g} µm): no response to fit")
    return rec


def load_record(path, columns: Columns | None = None) -> Record:
    """Load and check one recording (see module docstring for the formats)."""
    c = columns or Columns()
    p = Path(path).expanduser()
    if not p.exists():
        raise DataError(f"{p}: no such file or bag")
    if p.is_dir() or p.suffix.lower() == ".mcap":
        return _from_bag(p, c)
    return _from_table(p, c)
