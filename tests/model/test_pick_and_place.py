"""Pick-and-place metrics on hand-made episodes whose answers are known, and objects.csv."""

from __future__ import annotations

import numpy as np
import pytest

from maples_drake.base.errors import InputError
from maples_drake.model.pick_and_place import (
    ObjectLog,
    pick_and_place_metrics,
    read_objects_csv,
    write_objects_csv,
)

DT = 0.02
T = np.arange(0.0, 6.0 + DT / 2, DT)
BOX = (np.array([0.2, 0.3, 0.0]), np.array([0.4, 0.5, 0.15]))
REST = 0.025


def episode():
    """Block a: lifted 5 cm from t = 1.0 to 2.6 s, carried into the box, set down at rest from
    t = 3.0 s. Block b: lifted only 0.3 s (no pick). Block c: lifted from 1.0 s to 2.0 s, then
    falls outside the box at t = 2.0 s while the grip is closed (a drop)."""
    n = len(T)
    p = np.zeros((n, 3, 3))
    p[:, 0] = [0.5, -0.1, REST]
    p[:, 1] = [0.5, 0.0, REST]
    p[:, 2] = [0.5, 0.1, REST]
    up_a = (T >= 1.0) & (T < 2.6)
    p[up_a, 0, 2] = REST + 0.05
    carry = T >= 2.6
    p[carry, 0] = [0.3, 0.4, REST + 0.05]
    p[T >= 3.0, 0] = [0.3, 0.4, REST]
    p[(T >= 1.0) & (T < 1.3), 1, 2] = REST + 0.04
    p[(T >= 1.0) & (T < 2.0), 2, 2] = REST + 0.05
    grip = np.where((T >= 0.9) & (T < 2.9), 1.0, 0.0)
    return ObjectLog(T.copy(), ("block_a", "block_b", "block_c"), p, np.zeros((n, 3))), grip


def test_picked_placed_dropped_and_their_times():
    objects, grip = episode()
    m = pick_and_place_metrics(objects, grip=grip, place_region=BOX)
    a, b, c = m["objects"]
    assert a["picked"] and a["placed"] and a["dropped"] == 0
    assert a["time_to_pick"] == pytest.approx(1.0) and a["time_to_place"] == pytest.approx(3.0)
    assert not b["picked"] and not b["placed"] and b["time_to_pick"] is None
    assert c["picked"] and not c["placed"] and c["dropped"] == 1
    assert (m["picked"], m["placed"], m["dropped"]) == (2, 1, 1)
    assert m["task_time"] is None  # not every block was placed


def test_a_release_on_the_table_is_not_a_drop_and_all_placed_gives_the_task_time():
    objects, grip = episode()
    grip = np.where(T < 1.95, grip, 0.0)  # block c is let go on purpose (grip open) at 1.95 s
    m = pick_and_place_metrics(objects, grip=grip, place_region=BOX)
    assert m["objects"][2]["dropped"] == 0
    only_a = ObjectLog(objects.t, objects.names[:1], objects.positions[:, :1], objects.yaws[:, :1])
    assert pick_and_place_metrics(only_a, grip=grip, place_region=BOX)["task_time"] == (
        pytest.approx(3.0)
    )


def test_contact_force_before_the_close_and_the_takeover_jump():
    objects, grip = episode()
    forces = np.zeros((len(T), 3))
    forces[T < 0.9, 0] = np.linspace(0.0, 4.0, int(np.sum(T < 0.9)))  # bumps before closing
    forces[(T >= 0.9) & (T < 3.5), 0] = 100.0  # the grasp and its release: not clumsiness
    forces[T >= 4.0, 1] = 2.5  # a bump long after the release: clumsiness
    command = np.zeros((len(T), 3))
    command[T >= 2.0, 0] = 0.1  # 0.1 m/s step at t = 2.0 s
    command[T >= 4.0, 1] = 0.3  # a larger step far from any crossing
    weight = np.where(T < 2.01, 1.0, 0.0)  # the assistance takes over at 2.0 → 2.02 s
    m = pick_and_place_metrics(
        objects, grip=grip, place_region=BOX, finger_forces=forces, command=command, weight0=weight
    )
    assert m["objects"][0]["peak_contact_force_before_close"] == pytest.approx(4.0)
    assert m["objects"][1]["peak_contact_force_before_close"] == pytest.approx(2.5)
    assert m["objects"][2]["peak_contact_force_before_close"] == 0.0
    assert m["takeover_jump"] == pytest.approx(0.1)
    assert m["median_jump"] == 0.0


def test_objects_csv_round_trip_and_bad_files(tmp_path):
    objects, _ = episode()
    path = tmp_path / "objects.csv"
    write_objects_csv(path, objects)
    back = read_objects_csv(path)
    assert back.names == objects.names
    np.testing.assert_array_equal(back.t, objects.t)
    np.testing.assert_array_equal(back.positions, objects.positions)
    assert path.read_text().splitlines()[0] == "t,object,x,y,z,yaw"
    lines = path.read_text().splitlines()
    (tmp_path / "bad.csv").write_text("\n".join([lines[0], "0.0,block_a,1,2,nan,0"]) + "\n")
    with pytest.raises(InputError, match="line 2"):
        read_objects_csv(tmp_path / "bad.csv")
    (tmp_path / "gap.csv").write_text("\n".join(lines[:5] + lines[6:8]) + "\n")
    with pytest.raises(InputError, match="one row per object"):
        read_objects_csv(tmp_path / "gap.csv")


def test_a_block_chattering_on_the_box_floor_is_placed_and_one_sliding_out_is_not():
    objects, grip = episode()
    chatter = objects.positions.copy()
    later = T >= 3.0
    # ±1.5 mm at 25 Hz after landing (the contact step's chatter): at rest over 0.5 s.
    chatter[later, 0, 1] += 0.0015 * np.sign(np.sin(2 * np.pi * 25.0 * T[later]))
    a = pick_and_place_metrics(
        ObjectLog(T, objects.names, chatter, objects.yaws), grip=grip, place_region=BOX
    )["objects"][0]
    assert a["placed"] and a["time_to_place"] == pytest.approx(3.0)
    sliding = objects.positions.copy()
    sliding[later, 0, 0] += 0.02 * (T[later] - 3.0)  # 2 cm/s towards the wall, still inside
    assert sliding[-1, 0, 0] < BOX[1][0]
    b = pick_and_place_metrics(
        ObjectLog(T, objects.names, sliding, objects.yaws), grip=grip, place_region=BOX
    )["objects"][0]
    assert not b["placed"]
