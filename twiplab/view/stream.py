"""Where Rerun data goes: the view modes (spawn, connect, serve, save, off) and their fallbacks.

* ``spawn`` — start the native viewer (``rr.spawn``, port ``view.grpc_port``) and stream to it. Without a
  display (Linux with neither ``DISPLAY`` nor ``WAYLAND_DISPLAY``) or without the ``rerun`` executable this
  says so on stderr and falls back to ``save``.
* ``connect`` — stream to a running viewer at ``view.url`` (default ``rerun+http://127.0.0.1:<grpc_port>/proxy``);
  if nothing listens there, says so and falls back to ``save``.
* ``serve`` — a web viewer: starts ``rerun --serve-web --bind <view.bind>`` (gRPC on ``grpc_port``, HTTP on
  ``web_port``, both bound to ``view.bind``, 127.0.0.1 unless the experiment says otherwise) as its own
  process, which keeps serving after twiplab exits (so a finished run can still be browsed; stop it with the
  printed ``kill`` command), or reuses one already listening there; then streams to it.
* ``save`` — an ``.rrd`` file (beside the log: ``run.mcap`` → ``run.rrd``).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.parse
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from twiplab.errors import TwiplabError

MODES = ("off", "spawn", "connect", "serve", "save")
APPLICATION_ID = "twiplab"


@dataclass
class Target:
    """A resolved view destination (after fallbacks)."""

    mode: str
    rrd_path: Path | None = None
    url: str | None = None  # gRPC URL to connect to (connect, serve, spawn)
    bind: str = "127.0.0.1"
    grpc_port: int = 9876
    web_port: int = 9090
    web_url: str | None = None
    server_pid: int | None = None
    requested: str = ""  # the mode asked for, when a fallback changed it

    def describe(self) -> str:
        if self.mode == "save":
            return f"Rerun recording: {self.rrd_path}"
        if self.mode == "serve":
            return f"web viewer: {self.web_url}"
        if self.mode == "connect":
            return f"streaming to the Rerun viewer at {self.url}"
        if self.mode == "spawn":
            return f"streaming to a native Rerun viewer (port {self.grpc_port})"
        return "view off"

    def to_json(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "rrd_path": str(self.rrd_path) if self.rrd_path else None,
            "url": self.url,
            "bind": self.bind,
            "grpc_port": self.grpc_port,
            "web_port": self.web_port,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Target:
        return cls(
            mode=d["mode"],
            rrd_path=Path(d["rrd_path"]) if d.get("rrd_path") else None,
            url=d.get("url"),
            bind=d.get("bind", "127.0.0.1"),
            grpc_port=int(d.get("grpc_port", 9876)),
            web_port=int(d.get("web_port", 9090)),
        )


def rrd_beside(log_path: str | Path) -> Path:
    """``run.mcap`` → ``run.rrd`` (the save mode's file)."""
    return Path(log_path).with_suffix(".rrd")


def display_available() -> tuple[bool, str]:
    """Whether a native viewer window can open here, and why not."""
    if sys.platform.startswith(("darwin", "win")):
        return True, ""
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return True, ""
    return False, "no display (neither DISPLAY nor WAYLAND_DISPLAY is set)"


def rerun_executable() -> str | None:
    return shutil.which("rerun")


def _host_port(url: str) -> tuple[str, int] | None:
    u = urllib.parse.urlparse(url.replace("rerun+http", "http", 1).replace("rerun+https", "https", 1))
    if not u.hostname:
        return None
    return u.hostname, u.port or (443 if u.scheme == "https" else 80)


def port_open(host: str, port: int, timeout: float = 0.3) -> bool:
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def resolve(
    mode: str,
    *,
    rrd_path: Path | None,
    url: str | None = None,
    bind: str = "127.0.0.1",
    grpc_port: int = 9876,
    web_port: int = 9090,
    stderr: TextIO | None = None,
) -> Target:
    """Decide where data goes; applies the fallbacks to ``save`` (saying why on ``stderr``)."""
    err = stderr if stderr is not None else sys.stderr
    if mode not in MODES:
        raise TwiplabError(f"view mode {mode!r}: expected one of {', '.join(MODES)}")
    t = Target(mode=mode, rrd_path=rrd_path, url=url, bind=bind, grpc_port=grpc_port, web_port=web_port)

    def fall_back(why: str) -> Target:
        if rrd_path is None:
            raise TwiplabError(
                f"view {mode}: {why}, and there is no file to save to instead (use --save FILE)"
            )
        print(f"twiplab: view {mode}: {why}; saving the view to {rrd_path} instead", file=err)
        t.requested = mode
        t.mode = "save"
        return t

    if mode == "spawn":
        ok, why = display_available()
        if not ok:
            return fall_back(why)
        if rerun_executable() is None:
            return fall_back("the `rerun` viewer executable is not on PATH")
        t.url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    elif mode == "connect":
        t.url = url or f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        hp = _host_port(t.url)
        if hp is None:
            raise TwiplabError(f"view.url {t.url!r}: not a URL like rerun+http://127.0.0.1:9876/proxy")
        if not port_open(*hp):
            return fall_back(f"no Rerun viewer is listening at {t.url}")
    elif mode == "serve":
        host = "127.0.0.1" if bind in ("0.0.0.0", "::", "") else bind
        t.url = f"rerun+http://{host}:{grpc_port}/proxy"
        t.web_url = f"http://{host}:{web_port}/?url=" + urllib.parse.quote(t.url, safe="")
    elif mode == "save" and rrd_path is None:
        raise TwiplabError("view save: no output file")
    return t


def start_web_server(t: Target, stderr: TextIO | None = None) -> None:
    """For ``serve``: a ``rerun --serve-web`` process on ``t.bind`` (reused if one already listens)."""
    err = stderr if stderr is not None else sys.stderr
    hp = _host_port(t.url or "")
    assert hp is not None
    if port_open(*hp) and port_open(hp[0], t.web_port):
        print(f"twiplab: reusing the Rerun web viewer already serving at {t.web_url}", file=err)
        return
    exe = rerun_executable()
    if exe is None:
        raise TwiplabError("view serve: the `rerun` executable (rerun-sdk's CLI) is not on PATH")
    cmd = [exe, "--serve-web", "--bind", t.bind, "--port", str(t.grpc_port)]
    cmd += ["--web-viewer-port", str(t.web_port)]
    proc = subprocess.Popen(
        cmd,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # keeps serving after twiplab exits
    )
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise TwiplabError(
                f"view serve: `{' '.join(cmd)}` exited with code {proc.returncode} "
                f"(port {t.grpc_port} or {t.web_port} in use?)"
            )
        if port_open(*hp, timeout=0.2):
            break
        time.sleep(0.05)
    else:
        proc.kill()
        raise TwiplabError(f"view serve: the Rerun server did not start listening on {hp[0]}:{hp[1]}")
    t.server_pid = proc.pid  # also its process group: the `rerun` launcher runs the viewer as a child
    print(
        f"twiplab: web viewer at {t.web_url} (bound to {t.bind}; the server keeps running after this "
        f"command: stop it with `kill -- -{proc.pid}`, its process group)",
        file=err,
    )


def open_recording(t: Target, blueprint: Any, recording_name: str) -> Any:
    """A ``rerun.RecordingStream`` sending to ``t`` with ``blueprint`` as its default blueprint."""
    import rerun as rr

    rec = rr.RecordingStream(APPLICATION_ID, send_properties=True)
    if t.mode == "save":
        assert t.rrd_path is not None
        rec.save(t.rrd_path, default_blueprint=blueprint)
    elif t.mode == "spawn":
        rec.spawn(port=t.grpc_port, connect=True, default_blueprint=blueprint)
    elif t.mode in ("connect", "serve"):
        rec.connect_grpc(t.url, default_blueprint=blueprint)
    else:
        raise TwiplabError(f"view mode {t.mode!r} has no recording")
    rec.send_recording_name(recording_name)
    return rec
