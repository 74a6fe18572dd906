"""The ArduCopter SITL binary: where it is, its parameter files, its command line, its process.

The binary: `--arducopter BIN`, else the environment variable HEXFTC_ARDUCOPTER, else
`../shared/ardupilot/arducopter` beside the repository (where CI has it). Its parameter files
(ArduPilot's Tools/autotest/default_params: copter.parm, copter-hexa.parm, ...): a `params/`
directory beside the binary, or the clone's Tools/autotest/default_params when the binary is
a clone's build/sitl/bin/arducopter. hexftc's own settings go in one more file, last
(`hexftc.parm`, written into the scratch directory: later files override earlier ones).

The process: started in a scratch directory of its own (eeprom.bin, logs, terrain), in its own
session (a Ctrl-C to the terminal reaches the driver only, which stops it in order), with
PR_SET_PDEATHSIG = SIGKILL (it goes when the driver goes, even killed -9), MAVLink only to
`udpclient:127.0.0.1:PORT` (SERIAL0; SERIAL1 and SERIAL2, TCP listeners on every interface by
default, set to none). Stopping: SIGTERM while the physics keeps answering (ArduPilot blocks
in its physics wait and was seen to outlive a SIGTERM by seconds without it), SIGKILL after a
grace period.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from hexftc.model.lifetime import die_with_parent

ENV_BINARY = "HEXFTC_ARDUCOPTER"
REPO_ROOT = Path(__file__).resolve().parents[2]
SHARED_BINARY = REPO_ROOT.parent / "shared" / "ardupilot" / "arducopter"
BASE_PARAMS = "copter.parm"
STOP_GRACE_S = 3.0


class ArduPilotError(ValueError):
    """Bad input about ArduCopter (no binary, no parameter files, a wrong version); one line."""


def find_binary(given: str | None = None) -> Path:
    """The binary to run (module docstring); ArduPilotError if none is usable."""
    if given:
        where, p = "--arducopter", Path(given).expanduser()
    elif os.environ.get(ENV_BINARY):
        where, p = ENV_BINARY, Path(os.environ[ENV_BINARY]).expanduser()
    elif SHARED_BINARY.exists():
        where, p = str(SHARED_BINARY.parent), SHARED_BINARY
    else:
        raise ArduPilotError(
            f"no ArduCopter SITL binary: give --arducopter BIN or set {ENV_BINARY} "
            "(README: building ArduCopter SITL)"
        )
    if not p.is_file():
        raise ArduPilotError(f"{where} = {p}: no such file")
    if not os.access(p, os.X_OK):
        raise ArduPilotError(f"{where} = {p}: not executable")
    return p.resolve()


def find_params(binary: Path, given: str | None = None) -> Path:
    """The directory holding ArduPilot's copter.parm (module docstring)."""
    cands = [Path(given).expanduser()] if given else []
    cands += [binary.parent / "params"]
    if len(binary.parents) > 3:  # ardupilot/build/sitl/bin/arducopter
        cands.append(binary.parents[3] / "Tools" / "autotest" / "default_params")
    for d in cands:
        if (d / BASE_PARAMS).is_file():
            return d.resolve()
    raise ArduPilotError(
        f"no ArduPilot parameter files ({BASE_PARAMS}) in {', '.join(str(c) for c in cands)}: "
        "give --ardupilot-params DIR (an ArduPilot clone's Tools/autotest/default_params)"
    )


def probe(binary: Path, timeout_s: float = 10.0) -> None:
    """ArduPilotError unless `BIN --help` looks like an ArduPilot SITL binary."""
    try:
        p = subprocess.run(
            [str(binary), "--help"], capture_output=True, text=True, timeout=timeout_s
        )
    except (OSError, subprocess.SubprocessError) as exc:
        raise ArduPilotError(f"{binary}: cannot run it ({exc})") from None
    text = p.stdout + p.stderr
    if "--model" not in text or "--defaults" not in text:
        raise ArduPilotError(f"{binary}: not an ArduPilot SITL binary (no --model in --help)")


def write_parm(path: Path, params: dict[str, float], comments: dict[str, str]) -> Path:
    """hexftc's parameter file: NAME VALUE lines, each with its reason as a comment above."""
    lines = ["# hexftc's settings for ArduCopter on the plant (docs/ardupilot.md)"]
    for name, value in params.items():
        if name in comments:
            lines.append(f"# {comments[name]}")
        v = int(value) if float(value).is_integer() else float(value)
        lines.append(f"{name} {v}")
    path.write_text("\n".join(lines) + "\n")
    return path


def command(binary: Path, defaults, instance: int, gcs_port: int, home_lla, yaw_deg) -> list[str]:
    """arducopter's command line: the JSON model on loopback, the defaults files, loopback-only
    MAVLink (SERIAL0 a UDP client of the ground station; SERIAL1, SERIAL2 off)."""
    lat, lon, alt = home_lla
    return [
        str(binary),
        "--model",
        "JSON:127.0.0.1",
        "--defaults",
        ",".join(str(d) for d in defaults),
        "-I",
        str(int(instance)),
        "--home",
        f"{lat:.9f},{lon:.9f},{alt:.3f},{yaw_deg % 360.0:.2f}",
        "--serial0",
        f"udpclient:127.0.0.1:{int(gcs_port)}",
        "--serial1",
        "none",
        "--serial2",
        "none",
    ]


NETNS_ENV = "HEXFTC_NETNS"  # set in the re-executed driver inside its network namespace
SIOCGIFFLAGS, SIOCSIFFLAGS, IFF_UP = 0x8913, 0x8914, 0x1


def netns_problem() -> str | None:
    """Why `--netns` cannot work here (None: it can): Linux `unshare` with user namespaces."""
    exe = shutil.which("unshare")
    if exe is None or not sys.platform.startswith("linux"):
        return "--netns needs Linux's unshare(1)"
    try:
        p = subprocess.run([exe, "--net", "--map-root-user", "true"], capture_output=True,
                           timeout=10)  # fmt: skip
    except (OSError, subprocess.SubprocessError) as exc:
        return f"--netns: unshare failed ({exc})"
    if p.returncode != 0:
        return f"--netns: no network namespace here ({p.stderr.decode(errors='replace').strip()})"
    return None


def reexec_in_netns(argv: list[str]) -> None:
    """Replace this process by the same command in a new network namespace of its own (user
    namespace, no privileges needed): only its loopback exists, so none of ArduPilot's
    sockets (its RC input and physics sockets listen on every interface) can be reached from
    outside. Same pid: signals and the exit code stay the caller's."""
    env = dict(os.environ, **{NETNS_ENV: "1"})
    cmd = ["unshare", "--net", "--map-root-user", sys.executable, "-m", "hexftc.cli", *argv]
    os.execvpe("unshare", cmd, env)


def loopback_up() -> None:
    """Inside a fresh network namespace: bring `lo` up (SIOCSIFFLAGS; we are its root)."""
    import fcntl
    import socket
    import struct

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        ifr = struct.pack("16sh", b"lo", 0)
        flags = struct.unpack("16sh", fcntl.ioctl(s, SIOCGIFFLAGS, ifr))[1]
        fcntl.ioctl(s, SIOCSIFFLAGS, struct.pack("16sh", b"lo", flags | IFF_UP))
    finally:
        s.close()


class ArduCopter:
    """The running binary (module docstring). `stop(serve)` calls `serve()` (one physics
    exchange) while it waits, so ArduPilot can leave its physics wait."""

    def __init__(self, cmd: list[str], workdir: Path, log_path: Path) -> None:
        self.cmd = cmd
        self.workdir = workdir
        self.log_path = log_path
        self._log = open(log_path, "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            cmd,
            cwd=workdir,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            preexec_fn=die_with_parent(signal.SIGKILL),
            start_new_session=True,
        )
        self.stopped_by: str | None = None

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, serve=None, grace_s: float = STOP_GRACE_S) -> int:
        """SIGTERM, serve the physics until it exits or grace_s passed, then SIGKILL."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            self.stopped_by = "SIGTERM"
            end = time.monotonic() + grace_s
            while self.proc.poll() is None and time.monotonic() < end:
                if serve is not None:
                    try:
                        serve()
                    except OSError:
                        serve = None
                else:
                    time.sleep(0.02)
            if self.proc.poll() is None:
                self.proc.kill()
                self.stopped_by = "SIGKILL"
        rc = self.proc.wait()
        if not self._log.closed:
            self._log.close()
        return rc

    def log_tail(self, n: int = 5) -> str:
        try:
            lines = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return " | ".join(lines[-n:])
