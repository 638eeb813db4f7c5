"""The launch file as an integrator reads it (launch / launch_ros are not on PyPI, so it is checked
statically here): every argument described, the ones issue 15 names present, both executables it
starts installed."""
from __future__ import annotations

import ast

from driving_intention.ros.launcher import REPO

LAUNCH = REPO / "launch" / "predictor.launch.py"


def _arguments() -> dict:
    tree = ast.parse(LAUNCH.read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "ARGUMENTS" for t in node.targets):
            out = {}
            for elt in node.value.elts:
                name, _, desc = elt.elts
                out[ast.literal_eval(name)] = ast.literal_eval(desc)
            return out
    raise AssertionError("no ARGUMENTS in the launch file")


def test_every_launch_argument_is_described():
    args = _arguments()
    for name in ("params_file", "use_sim_time", "namespace", "log_level", "model_file", "lane_map_file",
                 "input_topic", "output_topic", "lifecycle"):
        assert name in args, name
    for name, desc in args.items():
        assert isinstance(desc, str) and len(desc) > 20, name


def test_the_launch_file_starts_installed_executables_and_compiles():
    text = LAUNCH.read_text()
    compile(text, str(LAUNCH), "exec")
    assert 'executable="predictor"' in text and 'executable="predictor_lifecycle"' in text
    exe_dir = REPO / "install/driving_intention/lib/driving_intention"
    for exe in ("predictor", "predictor_lifecycle"):
        assert (exe_dir / exe).exists(), exe
    assert (REPO / "install/driving_intention/share/driving_intention/launch/predictor.launch.py").exists()


def test_readme_lists_the_launch_arguments():
    text = (REPO / "README.md").read_text()
    section = text.split("## Plug it into a stack", 1)[1].split("\n## ", 1)[0]
    for name in _arguments():
        assert f"`{name}`" in section, name
