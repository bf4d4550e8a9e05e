"""Real autopilots for tests: ArduCopter SITL and PX4 SITL (SIH) from ``../shared/sitl``.

Each instance runs in its own temporary folder, on ports no other process holds
(instances of other test runs on the machine are skipped over), and is killed by
its PID when the test ends. Tests that need one skip, with the reason, when the
binaries are absent.

The folder is ``$MRTA_SITL`` or ``../shared/sitl`` beside the checkout.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

SITL_DIR = Path(
    os.environ.get("MRTA_SITL", Path(__file__).resolve().parents[1].parent / "shared" / "sitl")
)
ARDUCOPTER = SITL_DIR / "ardupilot" / "arducopter"
PX4_DIR = SITL_DIR / "px4"

#: Home of every instance (ArduPilot's own test site, Canberra): lat, lon, alt AMSL, heading.
HOME = (-35.363261, 149.165230, 584.0, 353.0)


@dataclass
class SitlVehicle:
    """One running autopilot.

    Attributes
    ----------
    autopilot : str
        ``"ardupilot"`` or ``"px4"``.
    instance : int
        ``-I`` (ArduPilot) or ``N`` (PX4).
    sysid : int
    url : str
        The ground station's link (what ``mrta --connect`` takes).
    observer_url : str
        A second link for an independent observer (ArduPilot serial1; PX4 API link).
    speedup : float
        Simulated seconds per wall second.
    """

    autopilot: str
    instance: int
    sysid: int
    url: str
    observer_url: str
    speedup: float
    workdir: Path
    process: subprocess.Popen = field(repr=False)
    log: Path = field(repr=False)

    def stop(self) -> None:
        if self.process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.process.pid, signal.SIGTERM)
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(self.process.pid, signal.SIGKILL)
                self.process.wait(timeout=5)

    def log_tail(self, lines: int = 30) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


def _tcp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _wait_for_text(path: Path, text: str, process: subprocess.Popen, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"SITL exited with {process.returncode}: {path.read_text()[-2000:]}")
        with contextlib.suppress(OSError):
            if text in path.read_text(errors="replace"):
                return
        time.sleep(0.05)
    raise RuntimeError(f"SITL did not print {text!r} within {timeout} s")


def require_ardupilot() -> None:
    if not os.access(ARDUCOPTER, os.X_OK):
        pytest.skip(f"ArduCopter SITL not found at {ARDUCOPTER} (set MRTA_SITL)")


def require_px4() -> None:
    if not os.access(PX4_DIR / "bin" / "px4", os.X_OK):
        pytest.skip(f"PX4 SITL not found at {PX4_DIR / 'bin' / 'px4'} (set MRTA_SITL)")


def _one_start_at_a_time(start):
    """Hold a lock from choosing free instance numbers until the instances hold their ports.

    Two test processes (pytest-xdist workers) that look for a free instance at the
    same moment both find the same one: seen with two workers starting PX4 at
    once, "PX4 server already running for instance 0" and the fixture failing.
    """
    import fcntl
    import functools

    @functools.wraps(start)
    def locked(*args, **kwargs):
        with open(Path(tempfile.gettempdir()) / "dec-mrta-sitl-start.lock", "a") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                return start(*args, **kwargs)
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)

    return locked


def _free_ardupilot_instances(count: int) -> list[int]:
    found = []
    for i in range(0, 40):
        if all(_tcp_free(5760 + 10 * i + k) for k in range(4)) and _udp_free(5501 + 10 * i):
            found.append(i)
            if len(found) == count:
                return found
    raise RuntimeError(f"no {count} free ArduPilot SITL instance numbers (ports 5760+10i)")


@_one_start_at_a_time
def start_ardupilot(
    count: int,
    root: Path,
    *,
    speedup: float = 10.0,
    home: tuple[float, float, float, float] = HOME,
    first_sysid: int = 1,
    same_sysid: bool = False,
    extra_params: dict[str, float] | None = None,
) -> list[SitlVehicle]:
    """Start `count` ArduCopter SITL instances (gripper on, `speedup`); each in ``root/ap-i``.

    System ids are `first_sysid`, `first_sysid` + 1, ...; with `same_sysid`, all
    `first_sysid` (a misconfigured swarm). The simulation of an instance starts
    when a client connects to its serial0 (``url``, TCP 5760+10i);
    ``observer_url`` is serial1 (TCP 5762+10i).
    """
    require_ardupilot()
    ap = ARDUCOPTER.parent
    defaults = [ap / "copter.parm", ap / "delivery.parm"]
    if extra_params:
        extra = root / "extra.parm"
        extra.write_text("".join(f"{k} {v}\n" for k, v in extra_params.items()))
        defaults.append(extra)
    out: list[SitlVehicle] = []
    try:
        for k, i in enumerate(_free_ardupilot_instances(count)):
            workdir = root / f"ap-{i}"
            workdir.mkdir(parents=True, exist_ok=True)
            log = workdir / "sitl.log"
            sysid = first_sysid if same_sysid else first_sysid + k
            cmd = [
                str(ARDUCOPTER),
                "--model", "+",
                "--speedup", f"{speedup:g}",
                "-I", str(i),
                "--sysid", str(sysid),
                "--defaults", ",".join(map(str, defaults)),
                "--home", ",".join(str(float(v)) for v in home),  # all digits: not :g
                "-w",
                "--serial0", "tcp:0",
            ]  # fmt: skip
            with open(log, "wb") as fh:
                proc = subprocess.Popen(
                    cmd, cwd=workdir, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
                )
            v = SitlVehicle(
                "ardupilot",
                i,
                sysid,
                f"tcp:127.0.0.1:{5760 + 10 * i}",
                f"tcp:127.0.0.1:{5762 + 10 * i}",
                speedup,
                workdir,
                proc,
                log,
            )
            out.append(v)
            _wait_for_text(log, "SERIAL1 on TCP port", proc, 20.0)
    except BaseException:
        for v in out:
            v.stop()
        raise
    return out


def _free_px4_instances(count: int) -> list[int]:
    found = []
    for n in range(0, 30):
        ports = (18570 + n, 14580 + n, 14280 + n, 13030 + n, 19450 + n)
        lock = Path(f"/tmp/px4_lock-{n}")
        busy = lock.exists() and _lock_held(lock)
        if not busy and all(_udp_free(p) for p in ports):
            found.append(n)
            if len(found) == count:
                return found
    raise RuntimeError(f"no {count} free PX4 SITL instance numbers")


def _lock_held(lock: Path) -> bool:
    import fcntl

    try:
        with open(lock) as fh:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(fh, fcntl.LOCK_UN)
    except OSError:
        return True
    return False


def _px4_bin(root: Path) -> Path:
    """A bin folder with the ``px4-*`` client links that rcS calls.

    In ``../shared`` they arrive as 3-byte files naming their target (the links
    were lost in the copy), so they are made again here, next to a link to the
    real binary.
    """
    bindir = root / "px4-bin"
    bindir.mkdir(parents=True, exist_ok=True)
    src = PX4_DIR / "bin"
    for entry in src.iterdir():
        dst = bindir / entry.name
        if dst.exists() or dst.is_symlink():
            continue
        if (
            entry.name.startswith("px4-")
            and entry.stat().st_size < 64
            and not os.access(entry, os.X_OK)
        ):
            dst.symlink_to("px4")
        else:
            dst.symlink_to(entry)
    return bindir


def _spawn(cmd: list[str], cwd: Path, env: dict, log: Path) -> subprocess.Popen:
    # One start in a CI run failed with an OSError from exec that three re-runs
    # did not repeat; a second try, then the error with the command.
    for attempt in range(3):
        try:
            with open(log, "wb") as fh:
                return subprocess.Popen(
                    cmd,
                    cwd=cwd,
                    env=env,
                    stdout=fh,
                    stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL,
                )
        except OSError as exc:
            if attempt == 2:
                raise RuntimeError(f"could not start {cmd[0]}: {exc}") from exc
            time.sleep(0.5)
    raise AssertionError("unreachable")


@_one_start_at_a_time
def start_px4(
    count: int,
    root: Path,
    *,
    speedup: float = 1.0,
    home: tuple[float, float, float, float] = HOME,
    params: dict[str, float] | None = None,
) -> list[SitlVehicle]:
    """Start `count` PX4 SIH instances, each with its own run folder under `root`.

    ``url`` is the GCS link as ``udpout`` to 18570+N (the first peer that talks
    to a PX4 UDP link is the one it answers for the whole run; the bridge's
    ``udpout`` sends from the fixed port 24570+N, so reconnecting works);
    ``observer_url`` the API link (udpout to 14580+N, sent from 20580+N).
    sysid is N+1.

    `speedup` is PX4_SIM_SPEED_FACTOR: SIH (lockstep) runs faster than the wall
    clock, measured by ATTITUDE/SYSTEM_TIME.time_boot_ms against wall time on
    2 shared cores: 4.7x at 5 (~35 % of a core), 9.2x at 10, 16x at 20 (1.5
    cores). Everything in the vehicle scales with it (repeats, timeouts).
    """
    require_px4()
    out: list[SitlVehicle] = []
    env_base = dict(os.environ)
    env_base.update(
        PX4_RUN_DIR=str(root / "px4"),
        PX4_CLEAN="1",
        PX4_HOME_LAT=f"{home[0]}",
        PX4_HOME_LON=f"{home[1]}",
        PX4_HOME_ALT=f"{home[2]}",
        PX4_PARAM_SDLOG_MODE="-1",
    )
    if speedup != 1.0:
        env_base["PX4_SIM_SPEED_FACTOR"] = f"{speedup:g}"
    for name, value in (params or {}).items():
        env_base[f"PX4_PARAM_{name}"] = f"{value:g}"
    bindir = _px4_bin(root)
    env_base.update(PX4_SYS_AUTOSTART="10040", PX4_SIMULATOR="sihsim", PX4_SIM_MODEL="sihsim_quadx")
    try:
        for n in _free_px4_instances(count):
            workdir = root / "px4" / str(n)
            workdir.mkdir(parents=True, exist_ok=True)
            log = root / f"px4-{n}.log"
            # run-instance.sh's line, with our own bin folder (see _px4_bin)
            etc = str(PX4_DIR / "etc")
            cmd = [str(bindir / "px4"), "-d", "-i", str(n), "-w", str(workdir), etc]
            proc = _spawn(cmd, workdir, env_base, log)
            v = SitlVehicle(
                "px4",
                n,
                n + 1,
                f"udpout:127.0.0.1:{18570 + n}",
                f"udpout:127.0.0.1:{14580 + n}",
                speedup,
                workdir,
                proc,
                log,
            )
            out.append(v)
            _wait_for_text(log, "Startup script returned successfully", proc, 30.0)
    except BaseException:
        for v in out:
            v.stop()
        raise
    return out


@contextlib.contextmanager
def sitl(autopilot: str, count: int = 1, **kw) -> Iterator[list[SitlVehicle]]:
    """`count` instances of `autopilot` for the duration of a ``with`` block."""
    with tempfile.TemporaryDirectory(prefix=f"mrta-sitl-{autopilot}-") as tmp:
        start = start_ardupilot if autopilot == "ardupilot" else start_px4
        vehicles = start(count, Path(tmp), **kw)
        try:
            yield vehicles
        finally:
            for v in vehicles:
                v.stop()
