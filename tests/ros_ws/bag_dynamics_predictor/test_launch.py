"""The launch file and the parameters file, read without `launch` (it has no
wheel here): the names they use are the node's, and both are installed."""

from __future__ import annotations

import ast

import yaml
from support import ROOT

PACKAGE = ROOT / "ros_ws" / "src" / "bag_dynamics_predictor"
INSTALLED = ROOT / "ros_ws" / "install" / "bag_dynamics_predictor" / "share" / "bag_dynamics_predictor"
LAUNCH = PACKAGE / "launch" / "predictor.launch.py"


def _calls(tree: ast.AST, name: str) -> list[ast.Call]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", None) == name]


def _keywords(call: ast.Call) -> dict[str, ast.expr]:
    return {k.arg: k.value for k in call.keywords}


def test_launch_file_starts_the_node_under_its_namespace_with_the_params_file():
    tree = ast.parse(LAUNCH.read_text())
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description" for n in tree.body)
    arguments = {ast.literal_eval(c.args[0]): c for c in _calls(tree, "DeclareLaunchArgument") if c.args
                 and isinstance(c.args[0], ast.Constant)}  # fmt: skip
    assert ast.literal_eval(_keywords(arguments["namespace"])["default_value"]) == "bag_dynamics"
    assert {"params_file", "task", "bundle_path", "use_sim_time"} <= set(arguments)
    assert "predictor.yaml" in ast.unparse(_keywords(arguments["params_file"])["default_value"])
    (node,) = _calls(tree, "LifecycleNode")
    kw = _keywords(node)
    assert ast.literal_eval(kw["executable"]) == "predictor_node"
    assert "namespace" in ast.unparse(kw["namespace"]) and "params_file" in ast.unparse(kw["parameters"])
    inputs = ast.literal_eval(next(n.value for n in tree.body if isinstance(n, ast.Assign)
                                   and getattr(n.targets[0], "id", "") == "INPUTS"))  # fmt: skip
    source = (PACKAGE / "bag_dynamics_predictor" / "predictor_node.py").read_text()
    for name in inputs:  # every remapped input is a relative name the node subscribes to
        assert f'"{name}"' in source, name
    assert (INSTALLED / "launch" / "predictor.launch.py").is_file()


def test_params_file_sets_only_declared_parameters_for_any_node_name():
    params = yaml.safe_load((PACKAGE / "config" / "predictor.yaml").read_text())
    assert list(params) == ["/**"], "a wildcard key applies the file under any namespace and node name"
    declared = (PACKAGE / "bag_dynamics_predictor" / "parameters.py").read_text()
    names = params["/**"]["ros__parameters"]
    for name in names:
        assert f'"{name}"' in declared, f"predictor.yaml sets {name}, which the node does not declare"
    assert names["workers"] >= 1 and names["torch_threads"] == 1 and names["autostart"] is True
    assert (INSTALLED / "config" / "predictor.yaml").read_text() == (PACKAGE / "config" / "predictor.yaml").read_text()


def test_rviz_config_and_foxglove_layout_show_the_nodes_topics():
    import json

    rviz = yaml.safe_load((PACKAGE / "viz" / "predictor.rviz").read_text())
    shown = {d["Topic"]["Value"]: d["Class"] for d in rviz["Visualization Manager"]["Displays"] if "Topic" in d}
    assert shown["/bag_dynamics/rollout_markers"] == "rviz_default_plugins/MarkerArray"
    # The closed loop's truth (the world's keypoints) beside the planner's prediction and goal.
    assert shown["/bag_dynamics/keypoints"] == "rviz_default_plugins/PointCloud2"
    for planner in ("/bag_dynamics/planned_keypoints", "/bag_dynamics/goal_keypoints"):
        assert shown[planner] == "rviz_default_plugins/PoseArray"
    assert rviz["Visualization Manager"]["Global Options"]["Fixed Frame"] == "world"
    layout = json.loads((PACKAGE / "viz" / "foxglove_layout.json").read_text())
    topics = layout["configById"]["3D!predictor"]["topics"]
    # The node's live topic and the replay bag's two marker topics.
    assert {"/bag_dynamics/rollout_markers", "/truth/markers", "/predicted/markers"} <= set(topics)
    assert {"/bag_dynamics/keypoints", "/bag_dynamics/planned_keypoints", "/bag_dynamics/goal_keypoints"} <= set(topics)
    # And a planning start's bag (bagdyn plan's starts/<i>_bag): every cloud it may hold.
    from bag_dynamics_training.bags import schema
    from bag_dynamics_training.planning.bag import topics as planning_topics

    assert {t for t in planning_topics() if t != schema.TF_STATIC_TOPIC} <= set(topics)
    for name in ("predictor.rviz", "foxglove_layout.json"):
        assert (INSTALLED / "viz" / name).is_file(), name


def test_only_the_launch_arguments_given_override_the_params_file():
    """A user YAML with task: 5 loads task 5 unless task:=... is passed (the launch file used to
    pass task 1, an empty bundle_path and use_sim_time false after the file, over it)."""
    import pytest
    from bag_dynamics_predictor.launch_arguments import parameter_overrides
    from bag_dynamics_training.errors import BagDynamicsError

    assert parameter_overrides({"task": "", "bundle_path": "", "use_sim_time": ""}) == {}
    assert parameter_overrides({"task": "5"}) == {"task": 5}
    assert parameter_overrides({"bundle_path": "/b", "use_sim_time": "True"}) == {"bundle_path": "/b",
                                                                                  "use_sim_time": True}  # fmt: skip
    with pytest.raises(BagDynamicsError, match="launch argument task is 'five'"):
        parameter_overrides({"task": "five"})
    with pytest.raises(BagDynamicsError, match="use_sim_time is 'yes'"):
        parameter_overrides({"use_sim_time": "yes"})
    tree = ast.parse(LAUNCH.read_text())
    arguments = {ast.literal_eval(c.args[0]): c for c in _calls(tree, "DeclareLaunchArgument") if c.args
                 and isinstance(c.args[0], ast.Constant)}  # fmt: skip
    for name in ("task", "bundle_path", "use_sim_time"):  # not given: nothing over the file
        assert ast.literal_eval(_keywords(arguments[name])["default_value"]) == "", name
    (node,) = _calls(tree, "LifecycleNode")
    parameters = ast.unparse(_keywords(node)["parameters"])
    assert parameters.startswith("[LaunchConfiguration('params_file')") and "parameter_overrides" in parameters


def test_closed_loop_launch_starts_the_world_the_predictor_and_the_planner_on_one_clock():
    source = (PACKAGE / "launch" / "closed_loop.launch.py").read_text()
    tree = ast.parse(source)
    nodes = {ast.literal_eval(_keywords(c)["executable"]): _keywords(c) for c in _calls(tree, "Node")}
    assert set(nodes) == {"bag_world", "predictor_node", "planner_node"}
    for executable, kw in nodes.items():
        assert ast.unparse(kw["namespace"]) == "namespace", executable
        installed = ROOT / "ros_ws" / "install" / "bag_dynamics_predictor" / "lib" / "bag_dynamics_predictor"
        assert (installed / executable).is_file(), executable
    for executable in ("predictor_node", "planner_node"):  # both on the world's /clock
        assert "'use_sim_time': True" in ast.unparse(nodes[executable]["parameters"]), executable
    for executable in nodes:  # one task: the world's scene, the bundle it loads, what the planner plans
        assert "'task': value('task', int)" in ast.unparse(nodes[executable]["parameters"]), executable
    # Every parameter the launch file sets is one its node declares.
    sources = {name: (PACKAGE / "bag_dynamics_predictor" / f"{name}.py").read_text() for name in
               ("bag_world", "planner_node", "parameters")}  # fmt: skip
    for executable, file in (("bag_world", "bag_world"), ("planner_node", "planner_node"),
                             ("predictor_node", "parameters")):  # fmt: skip
        names = [k.value for d in nodes[executable]["parameters"].elts for k in d.keys]
        for name in names:
            if name != "use_sim_time":
                assert f'"{name}"' in sources[file], f"{executable} declares no {name}"
    assert (INSTALLED / "launch" / "closed_loop.launch.py").is_file()
