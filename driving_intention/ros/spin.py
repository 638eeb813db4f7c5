"""Running a predictor node until it is told to stop: the executables' ``main``.

Signals. rclpy's own signal handlers are not installed (``SignalHandlerOptions.NO``); SIGINT and
SIGTERM only set a flag, and the executor waits at most ``POLL_S`` of wall time at a go, so the node
notices a signal within that time whatever its clock does (wall time, ``use_sim_time`` with a
``/clock`` that stopped or never started). It then logs its shutdown line, finishes (a lifecycle node
through its shutdown transition), and exits with code 0. Further signals during shutdown -- launch
forwards Ctrl-C while the process group gets it too -- only bump a counter: no KeyboardInterrupt, no
traceback.
"""
from __future__ import annotations

import gc
import signal
import sys
import traceback

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from .. import ros_env
from ..online import limit_blas_threads
from .parameters import StartupError

POLL_S = 0.1          # longest wait of the executor before it looks at the signal flag [s, wall time]


class StopSignals:
    """SIGINT / SIGTERM set a flag (the first one's name is kept); nothing else happens in the handler."""

    def __init__(self):
        self.first: int | None = None
        self.count = 0

    def install(self) -> "StopSignals":
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, self._on)
        return self

    def _on(self, signum, frame) -> None:
        self.count += 1
        if self.first is None:
            self.first = signum

    def ignore_from_now(self) -> None:
        """Shut down: later signals are ignored (Python's finalisation would otherwise restore the default
        action, and a late second Ctrl-C would kill the exiting process with -2)."""
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, signal.SIG_IGN)

    @property
    def stop(self) -> bool:
        return self.first is not None

    @property
    def name(self) -> str:
        return signal.Signals(self.first).name if self.first is not None else ""


def params_file_problem(argv: list) -> str | None:
    """What is wrong with a ``--params-file`` of the command line that rcl would accept silently (a file
    that is valid YAML but holds no ``ros__parameters`` mapping at all); None when nothing is."""
    import yaml
    from pathlib import Path

    def has_params(d, depth=0) -> bool:
        return isinstance(d, dict) and depth < 16 and any(
            (k == "ros__parameters" and isinstance(v, dict)) or has_params(v, depth + 1) for k, v in d.items())

    for f in [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--params-file"]:
        try:
            d = yaml.safe_load(Path(f).read_text())
        except (OSError, UnicodeDecodeError, yaml.YAMLError, RecursionError):
            continue                        # rcl reports these itself, with the place
        if not isinstance(d, dict):
            return f"parameters file {f}: expected a mapping '<node name or /**>: ros__parameters: ...', got " \
                   f"{type(d).__name__}"
        if not has_params(d):
            return f"parameters file {f}: holds no 'ros__parameters' mapping (nothing would be set)"
    return None


def make_executor(kind: str):
    """The executor the node spins in: rclpy's SingleThreadedExecutor, or its experimental EventsExecutor
    (events queued in C++, callbacks run without the wait-set rebuild of every spin)."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    return SingleThreadedExecutor()


def run(make_node, argv=None, name: str = "predictor") -> int:
    """Start ROS, make the node (``make_node()``), spin it until SIGINT / SIGTERM; the exit code (0, or 2
    when start-up failed, with one line on stderr saying why)."""
    argv = sys.argv if argv is None else argv
    problem = ros_env.startup_problem()
    if problem:
        print(f"{name}: refusing to start: {problem}", file=sys.stderr)
        return 2
    problem = params_file_problem(list(argv))
    if problem:
        print(f"{name}: start-up failed: {problem}", file=sys.stderr)
        return 2
    limit_blas_threads(1)
    signals = StopSignals().install()
    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001 - e.g. an unparsable --params-file: one line, no traceback
        text = " ".join(str(exc).split())
        print(f"{name}: start-up failed: cannot initialise ROS (arguments / parameters file): {text}",
              file=sys.stderr)
        return 2
    node = None
    executor = None
    code = 0
    try:
        try:
            node = make_node()
        except StartupError:
            raise
        except Exception as exc:  # noqa: BLE001 - a start-up problem nobody foresaw: say so, exit 2
            raise StartupError(f"unexpected {type(exc).__name__}: {exc}\n{traceback.format_exc()}") from None
        gc.collect()
        gc.freeze()        # the model, map and ROS objects of start-up: out of every later collection
        executor = make_executor(getattr(node, "params", {}).get("executor", "single_threaded"))
        executor.add_node(node)
        while not signals.stop and rclpy.ok():
            executor.spin_once(timeout_sec=POLL_S)
    except StartupError as exc:
        print(f"{name}: start-up failed: {exc}", file=sys.stderr)
        code = 2
    except ExternalShutdownException:
        pass
    finally:
        if node is not None:
            why = f"on {signals.name}" if signals.stop else "(ROS shut down)"
            text = f"shutting down {why} after {getattr(node, 'answered', 0)} answered messages"
            if rclpy.ok():
                node.get_logger().info(text)
            else:
                print(f"[{name}] {text}", file=sys.stderr)
            try:
                finish = getattr(node, "finish", None)
                if finish is not None and rclpy.ok():
                    finish()
            except Exception as exc:  # noqa: BLE001 - shutting down anyway
                print(f"[{name}] shutdown transition failed: {type(exc).__name__}: {exc}", file=sys.stderr)
            if executor is not None:
                executor.shutdown(timeout_sec=0.5)
            node.destroy_node()
        rclpy.try_shutdown()
        signals.ignore_from_now()
    return code
