"""Where a recording goes: parsing ``--rerun`` sinks and the rerun viewer processes we start (and stop)."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Sequence

from planner.errors import InputError

from mecflight.signals import child_argv

__all__ = ["DEFAULT_GRPC_PORT", "DEFAULT_WEB_PORT", "listening", "no_display", "parse_sink", "pick_port",
           "RecorderError", "SinkSpec", "start_viewer_process", "stop_viewer_process"]

DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090


class RecorderError(RuntimeError):
    """The sink failed while recording (the viewer went away, the file cannot be written)."""


@dataclass(frozen=True)
class SinkSpec:
    kind: Literal["spawn", "serve", "save"]
    path: Path | None = None  # for "save"

    def __str__(self) -> str:
        return f"save:{self.path}" if self.kind == "save" else self.kind


def parse_sink(spec: str) -> SinkSpec:
    """``"spawn"``, ``"serve"`` or ``"save:PATH.rrd"``; anything else is an :class:`InputError`."""
    if not isinstance(spec, str):
        raise InputError("rerun", "", f"expected spawn, serve or save:PATH.rrd, got {spec!r}")
    text = spec.strip()
    if text in ("spawn", "serve"):
        return SinkSpec(text)  # type: ignore[arg-type]
    if text.startswith("save:"):
        raw = text[len("save:"):]
        if not raw:
            raise InputError("rerun", "save", "needs a path: save:PATH.rrd")
        path = Path(raw).expanduser()
        if path.suffix != ".rrd":
            raise InputError("rerun", "save", f"{raw}: the recording file must end in .rrd")
        parent = path.parent if str(path.parent) else Path(".")
        if not parent.is_dir():
            raise InputError("rerun", "save", f"{raw}: directory {parent} does not exist")
        if path.is_dir():
            raise InputError("rerun", "save", f"{raw}: is a directory")
        return SinkSpec("save", path)
    raise InputError("rerun", "", f"expected spawn, serve or save:PATH.rrd, got {spec!r}")


def _viewer_binary(sink: str) -> str:
    """The rerun CLI/viewer executable that ships in the rerun-sdk wheel."""
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        return override
    exe = "rerun.exe" if sys.platform.startswith("win") else "rerun"
    try:
        import rerun_cli

        candidate = Path(rerun_cli.__file__).parent / exe
        if candidate.is_file():
            return str(candidate)
    except ImportError:
        pass
    found = shutil.which("rerun")
    if found:
        return found
    raise InputError("rerun", sink, "no rerun viewer executable found (rerun-sdk without rerun_cli); "
                     "use --rerun save:PATH.rrd")


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def pick_port(preferred: int, avoid: int | None = None) -> int:
    if preferred != avoid and _port_free(preferred):
        return preferred
    while True:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port != avoid:
            return port


def listening(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


def _last_line(log: Any) -> str:
    log.flush()
    log.seek(0)
    lines = [ln.strip() for ln in log.read().decode(errors="replace").splitlines() if ln.strip()]
    for line in reversed(lines):
        if "error" in line.lower():
            return line
    return lines[-1] if lines else "no output"


def start_viewer_process(sink: str, args: list[str], ports: Sequence[int], *, settle_s: float,
                          timeout_s: float = 20.0) -> subprocess.Popen:
    """Start the rerun executable and wait until it listens on ``ports`` and survives ``settle_s``.

    The window of a native viewer fails only after its gRPC listener is up, hence the settle time.
    A process that exits is an :class:`InputError` quoting its last error line; one that never
    listens is killed (it is ours) and reported the same way.

    The ``serve`` server is ours and ends with us, even if we are SIGKILLed (Linux parent-death
    signal, :func:`mecflight.signals.child_argv`: otherwise it would hold its two ports for the
    next run); a ``spawn`` viewer is the user's window and outlives us. Both run in their own
    session, so a terminal's Ctrl-C or hang-up reaches only us and we stop the server ourselves.
    """
    binary = _viewer_binary(sink)
    log = tempfile.TemporaryFile()
    env = {**os.environ, "RERUN_APP_ONLY": "true"}  # what rr.spawn sets: no analytics prompt
    argv = [binary, *args]
    if sink == "serve":
        argv = child_argv(argv)
    try:
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=log, stderr=log,
                                env=env, start_new_session=True)
    except OSError as exc:
        log.close()
        raise InputError("rerun", sink, f"cannot start {binary}: {exc}") from None
    deadline = time.monotonic() + timeout_s
    try:
        while not all(listening(p) for p in ports):
            if time.monotonic() > deadline:
                raise InputError("rerun", sink, f"the rerun viewer did not listen on 127.0.0.1:{ports[0]} "
                                 f"within {timeout_s:.0f} s")
            try:
                proc.wait(timeout=0.05)
            except subprocess.TimeoutExpired:
                continue
            raise InputError("rerun", sink, f"the rerun viewer exited: {_last_line(log)}")
        try:
            proc.wait(timeout=settle_s)
        except subprocess.TimeoutExpired:
            return proc
        raise InputError("rerun", sink, f"the rerun viewer exited: {_last_line(log)}")
    except BaseException:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        raise
    finally:
        log.close()


def no_display() -> bool:
    if not sys.platform.startswith("linux"):
        return False
    return not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or os.environ.get("WAYLAND_SOCKET"))


# --------------------------------------------------------------------------- plan data


def stop_viewer_process(proc: subprocess.Popen) -> None:
    """Stop a child we started (the serve server), politely first."""
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)
