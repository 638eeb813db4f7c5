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


# ---------------------------------------------------------------------------------- launch/autoware.launch.py
AUTOWARE_LAUNCH = REPO / "launch" / "autoware.launch.py"


def _autoware_launch(monkeypatch, values: dict):
    """Run autoware.launch.py's node function with stand-ins for launch / launch_ros / ament_index_python
    (not on PyPI): the actions it returns, as (class name, keyword arguments), and its ARGUMENTS."""
    import importlib.util
    import sys
    import types

    class Action:
        def __init__(self, **kw):
            self.kw = kw

    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]

    mods = {"launch": types.ModuleType("launch"), "launch.actions": types.ModuleType("launch.actions"),
            "launch.substitutions": types.ModuleType("launch.substitutions"),
            "launch_ros": types.ModuleType("launch_ros"), "launch_ros.actions": types.ModuleType("launch_ros.actions"),
            "ament_index_python": types.ModuleType("ament_index_python"),
            "ament_index_python.packages": types.ModuleType("ament_index_python.packages")}
    mods["launch"].LaunchDescription = list
    mods["launch.actions"].DeclareLaunchArgument = lambda name, **kw: ("arg", name, kw)
    mods["launch.actions"].OpaqueFunction = lambda function: ("opaque", function)
    mods["launch.substitutions"].LaunchConfiguration = LaunchConfiguration
    mods["launch_ros.actions"].Node = type("Node", (Action,), {})
    mods["launch_ros.actions"].LifecycleNode = type("LifecycleNode", (Action,), {})
    mods["ament_index_python.packages"].get_package_share_directory = lambda pkg: f"/share/{pkg}"
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)
    spec = importlib.util.spec_from_file_location("autoware_launch_under_test", AUTOWARE_LAUNCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    declared = {a[1]: a[2]["default_value"] for a in description if a[0] == "arg"}
    context = {**declared, **values}
    (fn,) = [a[1] for a in description if a[0] == "opaque"]
    return [(type(a).__name__, a.kw) for a in fn(context)], declared, module.ARGUMENTS


def test_autoware_launch_file_arguments_are_described_and_compile():
    text = AUTOWARE_LAUNCH.read_text()
    compile(text, str(AUTOWARE_LAUNCH), "exec")
    tree = ast.parse(text)
    (args,) = [n.value for n in tree.body if isinstance(n, ast.Assign)
               and any(getattr(t, "id", "") == "ARGUMENTS" for t in n.targets)]
    names = {}
    for elt in args.elts:
        name, _, desc = elt.elts
        names[ast.literal_eval(name)] = ast.literal_eval(desc)
    for name in ("params_file", "lane_map_file", "use_lifecycle", "input_topic", "predicted_objects_topic"):
        assert name in names, name
    for name, desc in names.items():
        assert isinstance(desc, str) and len(desc) > 20, name
    assert 'executable="predictor"' in text and 'executable="predictor_lifecycle"' in text
    # installed with the package (setup.py's data_files take launch/*.py)
    setup = (REPO / "setup.py").read_text()
    assert '(f"share/{PACKAGE}/launch", glob.glob("launch/*.py"))' in setup


def test_autoware_launch_file_starts_the_autoware_mode(monkeypatch):
    actions, declared, _ = _autoware_launch(monkeypatch, {})
    assert declared["input_topic"] == "/perception/object_recognition/tracking/objects"
    assert declared["predicted_objects_topic"] == "/perception/object_recognition/objects"
    assert declared["use_lifecycle"] == "false"
    ((kind, kw),) = actions
    assert kind == "Node" and kw["executable"] == "predictor" and kw["name"] == "driving_intention_predictor"
    params_file, overrides = kw["parameters"]
    assert params_file == "/share/driving_intention/config/predictor.yaml"
    assert overrides["input_type"] == "tracked_objects"
    assert overrides["input_topic"] == "/perception/object_recognition/tracking/objects"
    assert overrides["predicted_objects_topic"] == "/perception/object_recognition/objects"
    # Autoware's map from its map loader's topic, no start map (not the parameter file's US-101 map)
    assert declared["vector_map_topic"] == "/map/vector_map" and overrides["vector_map_topic"] == "/map/vector_map"
    assert overrides["lane_map_file"] == "" and overrides["use_sim_time"] is False
    # every override is a parameter the node declares
    from driving_intention.ros.parameters import PARAMETERS
    assert set(overrides) - {"use_sim_time"} <= set(PARAMETERS)

    actions, _, _ = _autoware_launch(monkeypatch, {"use_lifecycle": "true", "lane_map_file": "/maps/site.osm",
                                                   "lanelet2_origin": "35.5,139.25", "params_file": "/p.yaml",
                                                   "use_sim_time": "true"})
    ((kind, kw),) = actions
    assert kind == "LifecycleNode" and kw["executable"] == "predictor_lifecycle"
    params_file, overrides = kw["parameters"]
    assert params_file == "/p.yaml" and overrides["lane_map_file"] == "/maps/site.osm"
    assert overrides["lanelet2_origin"] == [35.5, 139.25] and overrides["use_sim_time"] is True
    assert overrides["vector_map_topic"] == "/map/vector_map"            # the start map, replaced by Autoware's
    # no vector map topic: the map is the file's (the parameter file's without lane_map_file)
    actions, _, _ = _autoware_launch(monkeypatch, {"vector_map_topic": ""})
    ((_, kw),) = actions
    assert "vector_map_topic" not in kw["parameters"][1] and "lane_map_file" not in kw["parameters"][1]
