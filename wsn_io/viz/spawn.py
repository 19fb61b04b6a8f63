"""Rerun servers and viewers: URL hosts, port checks, and starting a native viewer."""

from __future__ import annotations

import ipaddress
import shutil
import socket
import sys
from pathlib import Path

from wsn_io.viz.flags import DEFAULT_BIND, DEFAULT_VIEWER_PORT


def url_host(bind: str) -> str:
    """The host to put in a URL for a server bound to ``bind``."""
    ip = ipaddress.ip_address(bind)
    if ip.is_unspecified:
        return "127.0.0.1" if ip.version == 4 else "[::1]"
    return f"[{bind}]" if ip.version == 6 else bind


def free_port(bind: str) -> int:
    """A free TCP port on ``bind`` (for ``serve 0``)."""
    fam = socket.AF_INET6 if ipaddress.ip_address(bind).version == 6 else socket.AF_INET
    with socket.socket(fam, socket.SOCK_STREAM) as s:
        s.bind((bind, 0))
        return int(s.getsockname()[1])


def check_port_free(bind: str, port: int) -> None:
    """Raise OSError now if ``bind:port`` is taken (Rerun would only log it, later)."""
    fam = socket.AF_INET6 if ipaddress.ip_address(bind).version == 6 else socket.AF_INET
    with socket.socket(fam, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # only a listener blocks it
        try:
            s.bind((bind, port))
        except OSError as e:
            raise OSError(e.errno, f"cannot serve Rerun on {bind}:{port}: {e.strerror}") from e


def _rerun_executable() -> str | None:
    """The ``rerun`` binary: next to this Python (the venv's bin) or on PATH."""
    here = Path(sys.executable).with_name("rerun")
    if here.exists():
        return str(here)
    return shutil.which("rerun")


def _viewer_listening(port: int, host: str = "127.0.0.1") -> bool:
    try:
        with socket.create_connection((host.strip("[]"), port), timeout=0.2):
            return True
    except OSError:
        return False


def spawn_viewer(port: int = DEFAULT_VIEWER_PORT, bind: str = DEFAULT_BIND) -> int | None:
    """Start a native viewer listening on ``bind:port`` unless one already listens there.

    ``rr.spawn`` starts ``rerun --port PORT`` (which binds 0.0.0.0); this passes
    ``--bind`` as well, through the binding ``rr.spawn`` uses. Returns the viewer's pid
    (``None`` when one was already there).
    """
    import rerun_bindings

    if _viewer_listening(port, url_host(bind)):
        return None
    exe = _rerun_executable()
    return rerun_bindings.spawn(
        port=port,
        memory_limit="75%",
        server_memory_limit="1GiB",
        hide_welcome_screen=True,
        detach_process=True,
        executable_name="rerun",
        executable_path=exe,
        extra_args=["--bind", bind],
        extra_env=[("RERUN_APP_ONLY", "true")],
    )

