"""``episode.mcap`` (maples_drake.model.episode_mcap): read back with the ``mcap`` library's own
reader, every channel has its schema, and its poses are ``trajectory.csv``'s."""

import json

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from maples_drake.apps.cli import main
from maples_drake.model.episode_mcap import CHANNELS
from maples_drake.model.operators import OperatorTrajectory, minimum_jerk, write_operator_csv
from maples_drake.systems.safety import COUNT_NAMES
from tests.support import PICK


def read_mcap(path):
    """{topic: [(log time ns, message dict)]} and {topic: (schema name, encoding, schema dict)}."""
    messages, schemas = {}, {}
    with open(path, "rb") as file:
        reader = make_reader(file)
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "json"
            schemas[channel.topic] = (schema.name, schema.encoding, json.loads(schema.data))
            messages.setdefault(channel.topic, []).append(
                (message.log_time, json.loads(message.data))
            )
    return messages, schemas


def csv_columns(path):
    table = np.genfromtxt(path, delimiter=",", names=True)
    return table


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    """simulate --mcap of a short reach in a scenario with an obstacle."""
    folder = tmp_path_factory.mktemp("episode")
    t = np.arange(31) / 50.0
    start, end = np.array([0.45, 0.0, 0.3]), np.array([0.55, -0.08, 0.07])
    reach = OperatorTrajectory(
        t=t, positions=start + minimum_jerk(t / 0.6)[:, None] * (end - start)
    )
    write_operator_csv(folder / "reach.csv", reach)
    data = yaml.safe_load(PICK.read_text())
    data.setdefault("constraints", {})["ellipsoids"] = [
        {"center": [0.3, 0.3, 0.2], "radii": [0.05, 0.05, 0.05]}
    ]
    scenario = folder / "s.yaml"
    scenario.write_text(yaml.safe_dump(data))
    out = folder / "out"
    args = [
        "simulate",
        str(scenario),
        "--operator-csv",
        str(folder / "reach.csv"),
        "--out",
        str(out),
    ]
    assert main([*args, "--controller", "mpc", "--mcap"]) == 0
    return out


def test_every_channel_has_its_schema(episode):
    messages, schemas = read_mcap(episode / "episode.mcap")
    expected = set(CHANNELS) - {"/gripper"}  # no gripper in this scenario
    assert set(messages) == expected
    for topic, (name, encoding, schema) in schemas.items():
        assert name == CHANNELS[topic] and encoding == "jsonschema"
        assert schema["title"] == name
        for key in messages[topic][0][1]:
            assert key in schema["properties"], (topic, key)
    assert schemas["/tool/pose"][0] == "foxglove.PoseInFrame"
    assert schemas["/goals"][0] == schemas["/obstacles"][0] == "foxglove.SceneUpdate"
    assert schemas["/tf"][0] == "foxglove.FrameTransform"


def test_the_poses_are_trajectory_csvs(episode):
    messages, _ = read_mcap(episode / "episode.mcap")
    table = csv_columns(episode / "trajectory.csv")
    t = table["t"]
    for topic, prefix in (
        ("/operator/pose", "op"),
        ("/reference/pose", "ref"),
        ("/tool/pose", "robot"),
    ):
        stream = messages[topic]
        assert len(stream) == len(t)
        np.testing.assert_allclose([ns for ns, _ in stream], t * 1e9, atol=0.5)
        got = np.array([[m["pose"]["position"][k] for k in "xyz"] for _, m in stream])
        expected = np.column_stack([table[f"{prefix}_{k}"] for k in "xyz"])
        np.testing.assert_array_equal(got, expected)  # float64 exactly, both ways
        for _, m in stream:
            assert m["frame_id"] == "world"
            assert m["pose"]["orientation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    u = np.array([[m["velocity"][k] for k in "xyz"] for _, m in messages["/command"]])
    np.testing.assert_array_equal(u, np.column_stack([table[f"u_{k}"] for k in "xyz"]))
    np.testing.assert_array_equal([m["w"] for _, m in messages["/goal_weight"]], table["w"])
    tool0 = [m for _, m in messages["/tf"] if m["child_frame_id"] == "tool0"]
    tf = np.array([[m["translation"][k] for k in "xyz"] for m in tool0])
    # the link's pose by forward kinematics of the logged joints, the tool sensor's measurement
    robot = np.column_stack([table[f"robot_{k}"] for k in "xyz"])
    np.testing.assert_allclose(tf, robot, rtol=0.0, atol=1e-12)


def test_the_scene_and_the_safety_counts(episode):
    messages, _ = read_mcap(episode / "episode.mcap")
    (goals,) = messages["/goals"]  # static goals: once
    cubes = goals[1]["entities"][0]["cubes"]
    centres = [[c["pose"]["position"][k] for k in "xyz"] for c in cubes]
    np.testing.assert_allclose(
        centres, [[0.4, -0.2, 0.05], [0.55, -0.08, 0.05], [0.55, 0.08, 0.05], [0.4, 0.2, 0.05]]
    )
    (obstacles,) = messages["/obstacles"]
    (sphere,) = obstacles[1]["entities"][0]["spheres"]
    assert sphere["size"] == {"x": 0.1, "y": 0.1, "z": 0.1}
    assert sphere["pose"]["position"] == {"x": 0.3, "y": 0.3, "z": 0.2}
    metrics = json.loads((episode / "metrics.json").read_text())
    last = messages["/safety"][-1][1]["counts"]
    assert set(last) == set(COUNT_NAMES)
    assert last == metrics["safety_interventions"]


def test_the_tf_tree_has_every_link_of_the_arm(episode):
    """``/tf`` holds world → link for each ``<link>`` of the arm's URDF at every step; each link
    is a rigid body (the distance between a joint's parent and child links never changes), and
    the tool keeps the orientation the velocity stage holds (pointing down, as at home)."""
    import xml.etree.ElementTree as ElementTree

    from maples_drake.model.robot import models_directory

    messages, _ = read_mcap(episode / "episode.mcap")
    urdf = ElementTree.parse(models_directory() / "ur5" / "ur5.urdf").getroot()
    links = {link.get("name") for link in urdf.findall("link")} - {"world"}
    steps = len(messages["/tool/pose"])
    by_link = {}
    for ns, m in messages["/tf"]:
        assert m["parent_frame_id"] == "world"
        by_link.setdefault(m["child_frame_id"], []).append((ns, m))
    assert set(by_link) == links
    position = {
        name: np.array([[m["translation"][k] for k in "xyz"] for _, m in stream])
        for name, stream in by_link.items()
    }
    for stream in by_link.values():
        assert len(stream) == steps
    for joint in urdf.findall("joint"):
        parent, child = joint.find("parent").get("link"), joint.find("child").get("link")
        if parent not in links:
            continue
        offset = np.linalg.norm(np.array(joint.find("origin").get("xyz").split(), float))
        distance = np.linalg.norm(position[child] - position[parent], axis=1)
        np.testing.assert_allclose(distance, offset, atol=1e-9)
    assert np.ptp(position["wrist_3_link"], axis=0).max() > 0.05  # the arm moved
    for _, m in by_link["tool0"]:
        r = m["rotation"]
        quaternion = np.array([r["w"], r["x"], r["y"], r["z"]])
        assert abs(np.linalg.norm(quaternion) - 1.0) < 1e-12
        # the tool's z axis, R_WT e_z, points down (W -z) within a degree
        w, x, y, z = quaternion
        z_axis = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
        assert z_axis[2] < -np.cos(np.radians(1.0))
