"""Every harness that starts a ROS context or a ROS process gets loopback-only discovery and its own
domain id from ONE place, driving_intention/ros_env.py -- checked statically over the repository's
Python and shell files -- and the node refuses to start outside that environment when asked to."""
from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from driving_intention import ros_env

REPO = Path(__file__).resolve().parents[1]
SKIP_DIRS = {".venv", "build", "install", "log", "out", ".cache", ".hypothesis", ".pytest_cache", "__pycache__",
             ".git", "driving_intention.egg-info"}
# a line that deliberately builds a non-loopback environment (negative tests) says so
DELIBERATE = "ros_env: deliberate"
# ROS executables of this project (and the ros2 CLI); a subprocess that starts one needs ros_env's environment
ROS_EXE = re.compile(r"installed_executable|predictor_executable|feed_executable|\bros2\b|['\"/]predictor['\"]|['\"/]sumo_feed['\"]|"
                     r"lib/driving_intention/")
# deployment files, not harnesses: the system's own ROS environment applies (documented in the file)
EXEMPT = {"launch/predictor.launch.py": "the ros2 launch file for deployments (environment of the system)"}


def repo_files(suffixes):
    for root, dirs, files in os.walk(REPO):
        dirs[:] = [d for d in dirs if d not in SKIP_DIRS]
        for f in files:
            p = Path(root) / f
            rel = p.relative_to(REPO).as_posix()
            if p.suffix in suffixes or (not p.suffix and suffixes == (".sh",) and _is_shell(p)):
                yield rel, p


def _is_shell(p: Path) -> bool:
    try:
        return p.read_bytes()[:64].startswith(b"#!") and b"sh" in p.read_bytes()[:64].split(b"\n")[0]
    except OSError:
        return False


def _calls(node):
    return [n for n in ast.walk(node) if isinstance(n, ast.Call)]


def _dotted(f) -> str:
    parts = []
    while isinstance(f, ast.Attribute):
        parts.append(f.attr)
        f = f.value
    if isinstance(f, ast.Name):
        parts.append(f.id)
    return ".".join(reversed(parts))


def _uses_ros_env(node, names=("ros_env.apply", "ros_env.check", "ros_env.startup_problem",
                               "ros_env.ros_environment")) -> bool:
    return any(_dotted(c.func) in names for c in _calls(node))


def _scopes(tree):
    """(function or class node, its parents) for every def of the module."""
    out = []

    def visit(n, parents):
        for ch in ast.iter_child_nodes(n):
            if isinstance(ch, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                out.append((ch, parents))
                visit(ch, parents + [ch])
            else:
                visit(ch, parents)
    visit(tree, [])
    return out


def ros_sites():
    """Every rclpy.init and every subprocess start of a ROS executable in the repository's Python files,
    with whether it goes through ros_env: (file, line, what, compliant, why)."""
    sites = []
    for rel, p in repo_files((".py",)):
        if rel in EXEMPT or rel == "driving_intention/ros_env.py":
            continue
        src = p.read_text()
        tree = ast.parse(src)
        module_applies = any(_uses_ros_env(st, ("ros_env.apply",)) for st in tree.body
                             if not isinstance(st, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)))
        scopes = _scopes(tree)
        funcs = {s.name: s for s, _ in scopes if not isinstance(s, ast.ClassDef)}

        def enclosing(call):
            best = None
            for s, parents in scopes:
                if s.lineno <= call.lineno <= s.end_lineno:
                    best = (s, parents)
            return best

        def fn_ok(fn, depth=0) -> tuple[bool, str]:
            if _uses_ros_env(fn):
                return True, f"{fn.name} calls ros_env"
            if depth > 3:
                return False, "no ros_env call found"
            callers = [s for s in funcs.values() if s is not fn and any(
                isinstance(c.func, ast.Name) and c.func.id == fn.name for c in _calls(s))]
            if callers and all(fn_ok(c, depth + 1)[0] for c in callers):
                return True, f"every caller of {fn.name} ({', '.join(c.name for c in callers)}) calls ros_env"
            return False, f"{fn.name} (and its callers) never call ros_env"

        for call in _calls(tree):
            name = _dotted(call.func)
            what = None
            if name in ("rclpy.init", "rclpy.utilities.init"):
                what = "rclpy.init"
            elif name.split(".")[-1] in ("Popen", "run", "call", "check_call", "check_output") and \
                    name.startswith(("subprocess", "Popen")) and call.args and \
                    ROS_EXE.search((ast.get_source_segment(src, call.args[0]) or "") + " " + _arg_names(src, call, tree)):
                what = "subprocess of a ROS executable"
            if what is None:
                continue
            enc = enclosing(call)
            if module_applies:
                ok, why = True, "the module applies ros_env at import"
            elif enc is None:
                ok, why = False, "module-level ROS start without ros_env"
            else:
                fn, parents = enc
                if what.startswith("subprocess"):
                    env_kw = any(k.arg == "env" for k in call.keywords)
                    cls = next((q for q in reversed(parents + [fn]) if isinstance(q, ast.ClassDef)), None)
                    scope_ok = _uses_ros_env(fn) or (cls is not None and _uses_ros_env(cls))
                    ok = env_kw and scope_ok
                    why = "env= from ros_env.ros_environment" if ok else "no env= from ros_env"
                else:
                    ok, why = fn_ok(fn)
            sites.append((rel, call.lineno, what, ok, why))
    return sites


def _arg_names(src, call, tree) -> str:
    """The source of the assignments of a Name passed as the command (e.g. ``args = [exe, ...]``)."""
    a = call.args[0]
    key = ast.get_source_segment(src, a) or ""
    out = []
    for n in ast.walk(tree):
        if isinstance(n, ast.Assign) and any(ast.get_source_segment(src, t) == key for t in n.targets):
            out.append(ast.get_source_segment(src, n.value) or "")
    return " ".join(out)


def test_every_ros_start_in_python_goes_through_ros_env():
    sites = ros_sites()
    bad = [s for s in sites if not s[3]]
    assert not bad, "ROS started without ros_env:\n" + "\n".join(f"  {f}:{ln} {w}: {why}" for f, ln, w, _, why in bad)
    found = {(f, w) for f, _, w, _, _ in sites}
    # the scan is not vacuous: it sees the known harnesses
    for f in ("driving_intention/bench.py", "driving_intention/ros/replay.py", "driving_intention/ros/spin.py",
              "driving_intention/ros/sumo_feed.py", "driving_intention/soak.py", "test/conftest.py"):
        assert (f, "rclpy.init") in found, f
    # every process of an executable of this package starts in launcher.RosProcess (tests included)
    assert ("driving_intention/ros/launcher.py", "subprocess of a ROS executable") in found


def test_no_harness_sets_the_ros_environment_by_itself():
    """ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_DOMAIN_ID / ROS_STATIC_PEERS are only ever set by ros_env.py
    (a line that does it on purpose, in a negative test, is marked ``# ros_env: deliberate``)."""
    var = r"(ROS_AUTOMATIC_DISCOVERY_RANGE|ROS_DOMAIN_ID|ROS_STATIC_PEERS|ROS_LOCALHOST_ONLY)"
    py_set = re.compile(r"\[\s*['\"]" + var + r"['\"]\s*\]\s*=(?!=)|setdefault\(\s*['\"]" + var + r"|putenv\(\s*['\"]" + var
                        + r"|\bdomain_id\s*=\s*\d")
    sh_set = re.compile(r"(^|\s|;)(export\s+)?" + var + r"=")
    bad = []
    for rel, p in list(repo_files((".py",))) + list(repo_files((".sh",))) + [("Makefile", REPO / "Makefile")]:
        if rel == "driving_intention/ros_env.py" or rel in EXEMPT:
            continue
        for i, line in enumerate(p.read_text().splitlines(), 1):
            if DELIBERATE in line or line.lstrip().startswith("#"):
                continue
            rx = py_set if rel.endswith(".py") else sh_set
            if rx.search(line):
                bad.append(f"{rel}:{i}: {line.strip()}")
    assert not bad, "the ROS environment is set outside ros_env.py:\n" + "\n".join(bad)


def test_shell_harnesses_take_the_environment_from_ros_env():
    """A shell file that runs ROS (the ros2 CLI, the node, the feed, the test suite that starts them)
    evaluates ``python3 -m driving_intention.ros_env`` first; the driving-intention replay / bench /
    soak commands apply ros_env themselves."""
    runs_ros = re.compile(r"^\s*(exec\s+|nohup\s+)?[\w./${}-]*(\bros2|/predictor|\bsumo_feed)(\s|$)|"
                          r"\bmake\s+test\b|\bpytest\b")
    bad = []
    shells = list(repo_files((".sh",)))
    assert any(rel == ".ci/run" for rel, _ in shells)
    for rel, p in shells:
        text = p.read_text()
        lines = [ln for ln in text.splitlines() if not ln.lstrip().startswith("#")]
        uses = [ln for ln in lines if runs_ros.search(ln)]
        if not uses:
            continue
        if rel == "scripts/test.sh":
            continue        # runs pytest, whose conftest.py applies ros_env (checked above)
        if "driving_intention.ros_env" not in text:
            bad.append(f"{rel}: {uses[0].strip()}")
    assert not bad, "shell harnesses running ROS without ros_env:\n" + "\n".join(bad)
    for mod, fn in (("driving_intention.ros.replay", "replay_bag"), ("driving_intention.bench", "bench_e2e"),
                    ("driving_intention.soak", "run_soak")):
        src = (REPO / (mod.replace(".", "/") + ".py")).read_text()
        tree = ast.parse(src)
        f = next(n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == fn)
        assert _uses_ros_env(f, ("ros_env.apply",)), f"{mod}.{fn} does not apply ros_env"


def test_ros_env_shell_exports_work_without_ros():
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "DRIVING_INTENTION_REQUIRE"))}
    env["ROS_STATIC_PEERS"] = "192.0.2.1"           # ros_env: deliberate (must be removed)
    r = subprocess.run(["bash", "-c", 'eval "$(python3 -m driving_intention.ros_env --domain-id 42)" && '
                        'python3 -m driving_intention.ros_env --check && env'], cwd=REPO, env=env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    got = dict(line.split("=", 1) for line in r.stdout.splitlines() if "=" in line)
    assert got["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and got["ROS_DOMAIN_ID"] == "42"
    assert got["DRIVING_INTENTION_REQUIRE_LOOPBACK"] == "1" and "ROS_STATIC_PEERS" not in got
    r = subprocess.run([sys.executable, "-m", "driving_intention.ros_env", "--check"], cwd=REPO,
                       env={**env, "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, capture_output=True, text=True)  # ros_env: deliberate
    assert r.returncode == 1 and "SUBNET" in r.stderr


def test_ros_environment_and_check():
    env = ros_env.ros_environment(7, base={"ROS_STATIC_PEERS": "10.0.0.1", "PATH": "/bin"})
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and env["ROS_DOMAIN_ID"] == "7"
    assert "ROS_STATIC_PEERS" not in env and ros_env.check(env) is None
    assert "SUBNET" in ros_env.check({**env, "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"})   # ros_env: deliberate
    assert "STATIC_PEERS" in ros_env.check({**env, "ROS_STATIC_PEERS": "10.0.0.1"})        # ros_env: deliberate
    assert "not set" in ros_env.check({k: v for k, v in env.items() if k != "ROS_DOMAIN_ID"})
    # executables refuse only when a harness asked for loopback (DRIVING_INTENTION_REQUIRE_LOOPBACK=1)
    subnet = {**env, "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}                             # ros_env: deliberate
    assert "SUBNET" in ros_env.startup_problem(subnet) and ros_env.startup_problem(env) is None
    assert ros_env.startup_problem({**subnet, "DRIVING_INTENTION_REQUIRE_LOOPBACK": "0"}) is None
    # this test process runs on its own domain, loopback only (conftest.py)
    assert ros_env.check() is None and os.environ["ROS_DOMAIN_ID"] != "0"


@pytest.mark.ros
@pytest.mark.parametrize("change, msg", [
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, "ROS_AUTOMATIC_DISCOVERY_RANGE is 'SUBNET'"),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": None}, "ROS_AUTOMATIC_DISCOVERY_RANGE is ''"),
    ({"ROS_STATIC_PEERS": "192.0.2.7"}, "ROS_STATIC_PEERS is set"),
    ({"ROS_DOMAIN_ID": None}, "ROS_DOMAIN_ID is not set"),
])
def test_node_refuses_a_non_loopback_environment(change, msg):
    from driving_intention.ros.launcher import Predictor
    from ros_util import topics
    p = Predictor(topics())
    for k, v in change.items():
        if v is None:
            p.env.pop(k, None)
        else:
            p.env[k] = v                            # ros_env: deliberate
    assert p.env["DRIVING_INTENTION_REQUIRE_LOOPBACK"] == "1"
    p.start()
    try:
        rc = p.proc.wait(30)
    finally:
        p.stop()
        log = p.log()
        p._dir.cleanup()
    assert rc == 2 and "refusing to start" in log and msg in log, log
    assert "predictor ready" not in log
