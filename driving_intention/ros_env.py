"""The one place where every harness gets its ROS 2 environment: loopback only, own domain id.

Every process that starts a ROS context from this project -- tests, benchmarks, replay, the demo,
CI -- takes its environment from `ros_environment()` (or calls `apply()` in-process before
``rclpy.init``). It sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` so that Fast DDS keeps
discovery and data on 127.0.0.1, and a ``ROS_DOMAIN_ID`` of its own so parallel runs do not see
each other. `check()` is what the node calls at start-up to refuse a non-loopback configuration
when ``DRIVING_INTENTION_REQUIRE_LOOPBACK=1`` (set by all harnesses).

No rclpy import here: harnesses use this before any ROS library is loaded.
"""
from __future__ import annotations

import os
import random

LOOPBACK = "LOCALHOST"
DOMAIN_MIN, DOMAIN_MAX = 1, 101   # ROS_DOMAIN_ID 0..101 are safe with Fast DDS default ports


def pick_domain_id(seed: int | None = None) -> int:
    """A domain id for one harness run: from $ROS_DOMAIN_ID_BASE + pid, else random."""
    rnd = random.Random(seed if seed is not None else (os.getpid() * 7919) ^ int.from_bytes(os.urandom(2), "little"))
    return rnd.randint(DOMAIN_MIN, DOMAIN_MAX)


def ros_environment(domain_id: int | None = None, base: dict | None = None) -> dict:
    """A copy of ``base`` (default: os.environ) with loopback-only discovery and a domain id."""
    env = dict(os.environ if base is None else base)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = LOOPBACK
    env.pop("ROS_STATIC_PEERS", None)
    env["ROS_DOMAIN_ID"] = str(pick_domain_id() if domain_id is None else int(domain_id))
    env["DRIVING_INTENTION_REQUIRE_LOOPBACK"] = "1"
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    return env


def apply(domain_id: int | None = None) -> int:
    """Set the loopback environment in this process (before rclpy.init); returns the domain id."""
    env = ros_environment(domain_id)
    for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID", "DRIVING_INTENTION_REQUIRE_LOOPBACK"):
        os.environ[k] = env[k]
    os.environ.pop("ROS_STATIC_PEERS", None)
    return int(env["ROS_DOMAIN_ID"])


def check(env: dict | None = None) -> str | None:
    """None when the environment is loopback-only, else a message saying what is wrong."""
    env = os.environ if env is None else env
    rng = env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "")
    if rng != LOOPBACK:
        return (f"ROS_AUTOMATIC_DISCOVERY_RANGE is {rng!r}, not {LOOPBACK!r}: discovery would leave this "
                "machine")
    if env.get("ROS_STATIC_PEERS"):
        return "ROS_STATIC_PEERS is set: traffic would go to other hosts"
    if "ROS_DOMAIN_ID" not in env:
        return "ROS_DOMAIN_ID is not set: runs on this machine would share domain 0"
    return None


def startup_problem(env: dict | None = None) -> str | None:
    """What a ROS executable of this project says before ``rclpy.init``: `check()`'s message when a
    harness asked for loopback only (``DRIVING_INTENTION_REQUIRE_LOOPBACK=1``) and did not get it."""
    env = os.environ if env is None else env
    return check(env) if env.get("DRIVING_INTENTION_REQUIRE_LOOPBACK") == "1" else None


def shell_exports(domain_id: int | None = None) -> str:
    """``export`` lines of `ros_environment` for shell harnesses: ``eval "$(python3 -m driving_intention.ros_env)"``."""
    import shlex
    env = ros_environment(domain_id)
    keys = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID", "DRIVING_INTENTION_REQUIRE_LOOPBACK")
    return "\n".join([f"export {k}={shlex.quote(env[k])}" for k in keys] + ["unset ROS_STATIC_PEERS"])


def main(argv=None) -> int:
    """``python3 -m driving_intention.ros_env [--domain-id N]`` prints the export lines (no ROS needed);
    ``--check`` says whether the current environment is loopback-only (exit 1 if not)."""
    import argparse
    import sys
    p = argparse.ArgumentParser(prog="python3 -m driving_intention.ros_env", description=__doc__.split("\n\n")[0])
    p.add_argument("--domain-id", type=int, default=None)
    p.add_argument("--check", action="store_true", help="check the current environment instead")
    a = p.parse_args(argv)
    if a.check:
        problem = check()
        print(problem or "loopback-only ROS environment", file=sys.stderr if problem else sys.stdout)
        return 1 if problem else 0
    print(shell_exports(a.domain_id))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
