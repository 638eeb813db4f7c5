"""Start the installed executables of this package (``predictor``, ``sumo_feed``) as separate
processes (tests, bench, replay, demo, soak).

Each process gets its environment from ros_env (loopback only, the caller's domain id) and its
parameters as a parameters file in a temporary folder of its own.
"""
from __future__ import annotations

import os
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import yaml

from .. import ros_env

REPO = Path(__file__).resolve().parents[2]


def installed_executable(name: str) -> Path:
    """This package's executable ``name``: the colcon-installed one (what `ros2 run` starts), else the
    venv console script, else one on PATH."""
    colcon = REPO / "install" / "driving_intention" / "lib" / "driving_intention" / name
    if colcon.exists():
        return colcon
    import shutil
    import sys
    exe = Path(sys.prefix) / "bin" / name
    if exe.exists():
        return exe
    found = shutil.which(name)
    if found:
        return Path(found)
    raise FileNotFoundError(f"no installed {name} executable (run make setup)")


def predictor_executable() -> Path:
    return installed_executable("predictor")


class RosProcess:
    """A running ROS executable of this package with a parameters file; use as a context manager.

    Its environment is ros_env's (loopback only, ``domain_id`` or the caller's) unless ``env`` is
    given (tests of a deliberately broken environment)."""

    def __init__(self, executable: str, params: dict | None = None, domain_id: int | None = None,
                 log_path: Path | None = None, extra_args: list | None = None, env: dict | None = None):
        self.name = executable
        self.params = dict(params or {})
        self.domain_id = domain_id if domain_id is not None else int(os.environ.get("ROS_DOMAIN_ID", ros_env.pick_domain_id()))
        self.env = env if env is not None else ros_env.ros_environment(self.domain_id)
        self._dir = tempfile.TemporaryDirectory(prefix=f"{executable}-")
        self.params_file = Path(self._dir.name) / "params.yaml"
        self.params_file.write_text(yaml.safe_dump({"/**": {"ros__parameters": self.params}}))
        self.log_path = Path(log_path) if log_path else Path(self._dir.name) / f"{executable}.log"
        self.args = [str(installed_executable(executable)), "--ros-args", "--params-file", str(self.params_file)] + \
            list(extra_args or [])
        self.proc: subprocess.Popen | None = None

    def start(self) -> "RosProcess":
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(self.args, env=self.env, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL)
        return self

    def wait_for(self, text: str, timeout: float = 30.0) -> None:
        """Until ``text`` is in the log; RuntimeError if the process ends first, TimeoutError after timeout."""
        deadline = time.time() + timeout
        while time.time() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"{self.name} exited with {self.proc.returncode}: {self.log()[-2000:]}")
            if text in self.log():
                return
            time.sleep(0.05)
        raise TimeoutError(f"{text!r} not in the log of {self.name} after {timeout} s: {self.log()[-2000:]}")

    def log(self) -> str:
        try:
            return self.log_path.read_text()
        except OSError:
            return ""

    def stop(self, sig=signal.SIGINT, timeout: float = 15.0) -> int:
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
        self._dir.cleanup()


class Predictor(RosProcess):
    """The ``predictor`` node as a separate process."""

    def __init__(self, params: dict | None = None, domain_id: int | None = None, log_path: Path | None = None,
                 extra_args: list | None = None):
        super().__init__("predictor", params, domain_id, log_path, extra_args)

    def wait_ready(self, timeout: float = 30.0) -> None:
        self.wait_for("predictor ready", timeout)
