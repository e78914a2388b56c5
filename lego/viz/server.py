"""One loopback-only meshcat server per kernel, started on first use and gone when the kernel is.

meshcat's own server binds its ZMQ socket to 127.0.0.1 but its web port to every interface
(tornado's `listen(port)` with no address); ours passes address="127.0.0.1" too. The server runs
as a child process in its own session (so interrupting a notebook cell does not kill it) and
stops (a) at interpreter exit (atexit kills its process group) and (b) on its own within about a
second when its parent dies without running atexit (a killed kernel): it watches its parent pid.

    python lego/viz/server.py            # a standalone server, prints zmq_url= and web_url=
                                         # (connect with meshcat.Visualizer(zmq_url=...))
"""

from __future__ import annotations

import argparse
import atexit
import os
import select
import signal
import subprocess
import sys
import time

HOST = "127.0.0.1"
START_TIMEOUT_S = 30.0

_state: dict = {"proc": None, "vis": None, "atexit": False}


# ------------------------------------------------------------------------------------------ server side
def _make_bridge():
    import tornado.web
    from meshcat.servers import zmqserver

    class LoopbackApplication(tornado.web.Application):
        def listen(self, port, address=HOST, **kwargs):  # meshcat calls listen(port): bind loopback only
            return super().listen(port, address=address, **kwargs)

    class LoopbackBridge(zmqserver.ZMQWebSocketBridge):
        def make_app(self):
            return LoopbackApplication([
                (r"/static/(.*)", zmqserver.StaticFileHandlerNoCache,
                 {"path": zmqserver.VIEWER_ROOT, "default_filename": zmqserver.VIEWER_HTML}),
                (r"/", zmqserver.WebSocketHandler, {"bridge": self}),
            ])

    return LoopbackBridge(host=HOST)


def main(argv: list[str] | None = None) -> int:
    import warnings

    warnings.simplefilter("ignore", DeprecationWarning)  # meshcat imports pyzmq's deprecated ioloop shim
    parser = argparse.ArgumentParser(description="meshcat server bound to 127.0.0.1 only")
    parser.add_argument("--parent-pid", type=int, default=None, help="exit when this process is gone")
    args = parser.parse_args(argv)
    import tornado.ioloop

    bridge = _make_bridge()
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={bridge.web_url}", flush=True)
    loop = tornado.ioloop.IOLoop.current()
    if args.parent_pid is not None:
        def watch_parent():
            if os.getppid() != args.parent_pid:  # re-parented: our parent died without cleaning up
                loop.stop()
        tornado.ioloop.PeriodicCallback(watch_parent, 500).start()
    signal.signal(signal.SIGTERM, lambda *_: loop.add_callback_from_signal(loop.stop))
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass
    return 0


# ------------------------------------------------------------------------------------------ client side
def _read_line(stream, deadline: float, proc: subprocess.Popen) -> str:
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise RuntimeError(f"lego.viz.server: no URL within {START_TIMEOUT_S:.0f} s (pid {proc.pid})")
        ready, _, _ = select.select([stream], [], [], min(left, 0.5))
        if ready:
            line = stream.readline().decode("utf-8", "replace").strip()
            if line:
                return line
        if proc.poll() is not None:
            raise RuntimeError(f"lego.viz.server exited with code {proc.returncode} before printing its URL")


def server_process() -> subprocess.Popen | None:
    """The running server subprocess of this interpreter, if any."""
    proc = _state["proc"]
    return proc if proc is not None and proc.poll() is None else None


def get_visualizer():
    """The kernel's meshcat Visualizer, connected to its loopback server (started on first call, then reused).

    Open `vis.url()` in a browser on this machine, or show it in a notebook with `vis.jupyter_cell()`.
    """
    import meshcat

    if _state["vis"] is not None and server_process() is not None:
        return _state["vis"]
    shutdown_visualizer()
    proc = subprocess.Popen(
        # run this file as a script, not `-m lego.viz.server`: that would import lego.viz (torch, matplotlib)
        [sys.executable, "-u", os.path.abspath(__file__), "--parent-pid", str(os.getpid())],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, start_new_session=True,
        bufsize=0,  # unbuffered: select() must see the second line, not a read-ahead buffer
    )
    _state["proc"] = proc
    if not _state["atexit"]:
        atexit.register(shutdown_visualizer)
        _state["atexit"] = True
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        zmq_url = _read_line(proc.stdout, deadline, proc).removeprefix("zmq_url=")
        _read_line(proc.stdout, deadline, proc)  # web_url=..., the Visualizer asks the server for it again
        _state["vis"] = meshcat.Visualizer(zmq_url=zmq_url)
    except BaseException:
        shutdown_visualizer()
        raise
    return _state["vis"]


def shutdown_visualizer() -> None:
    """Stop the kernel's server (its whole process group) and close our sockets; safe to call twice."""
    vis, proc = _state["vis"], _state["proc"]
    _state["vis"] = _state["proc"] = None
    if vis is not None:
        try:
            vis.window.zmq_socket.close(linger=0)
        except Exception:
            pass
    if proc is None:
        return
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=5)
        except (ProcessLookupError, PermissionError):
            pass
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)
    if proc.stdout is not None:
        proc.stdout.close()


if __name__ == "__main__":
    sys.exit(main())
