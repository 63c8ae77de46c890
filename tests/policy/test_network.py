"""The MAPLES policy network and its files (docs/learning.md, 'The policy', issue 4).

- the numpy forward, the torch forward (training's module and the exported weights) and Drake's
  native ``MultilayerPerceptron`` give the same commands;
- the lean run-time forward equals the vectorised one, and builds the inputs
  ``[x − x_d0, u_d0, x − g*0]``;
- policy files round-trip; a corrupt, truncated, mismatched or pickled file fails with an
  ``InputError`` naming the file and the array, and never executes code.
"""

from __future__ import annotations

import json
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from maples_drake.base.errors import InputError
from maples_drake.learning.train import PolicyNet, torch_forward
from maples_drake.policy.network import (
    POLICY_FORMAT,
    NumpyPolicy,
    PolicyWeights,
    card_path,
    load_policy,
    policy_features,
    read_card,
    save_policy,
    to_multilayer_perceptron,
)


def random_weights(seed: int = 0, activation: str = "tanh") -> PolicyWeights:
    rng = np.random.default_rng(seed)
    return PolicyWeights(
        W1=rng.standard_normal((128, 9)) * 3.0,
        b1=rng.standard_normal(128),
        W2=rng.standard_normal((3, 128)) * 0.1,
        b2=rng.standard_normal(3) * 0.1,
        activation=activation,
    )


@pytest.fixture
def features() -> np.ndarray:
    return np.random.default_rng(1).normal(scale=0.1, size=(64, 9))  # (B, 9)


def reference_forward(weights: PolicyWeights, f: np.ndarray) -> np.ndarray:
    """The network written out one unit at a time (an independent implementation)."""
    out = np.zeros(3)
    for j in range(128):
        a = sum(weights.W1[j, i] * f[i] for i in range(9)) + weights.b1[j]
        a = np.tanh(a) if weights.activation == "tanh" else max(a, 0.0)
        out += weights.W2[:, j] * a
    return out + weights.b2


# ---------------------------------------------------------------------------------------------
# Forward passes agree
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_numpy_torch_and_drake_mlp_forward_agree(features, activation):
    weights = random_weights(activation=activation)
    numpy_u = weights.forward(features)  # (B, 3)
    np.testing.assert_allclose(numpy_u[0], reference_forward(weights, features[0]), atol=1e-12)

    torch_u = torch_forward(weights, torch.from_numpy(features)).numpy()
    np.testing.assert_allclose(torch_u, numpy_u, rtol=0, atol=1e-12)

    mlp, parameters = to_multilayer_perceptron(weights)
    context = mlp.CreateDefaultContext()
    mlp.SetParameters(context, parameters)
    for f, u in zip(features[:8], numpy_u[:8], strict=True):
        mlp.get_input_port().FixValue(context, f)
        np.testing.assert_allclose(mlp.get_output_port().Eval(context), u, rtol=0, atol=1e-12)
    Y = np.zeros((3, len(features)), order="F")
    mlp.BatchOutput(context, np.asfortranarray(features.T), Y)
    np.testing.assert_allclose(Y.T, numpy_u, rtol=0, atol=1e-12)


def test_training_module_and_its_export_agree(features):
    torch.manual_seed(0)
    scale = (0.1, 0.1, 0.1, 0.25, 0.25, 0.25, 0.1, 0.1, 0.1)
    net = PolicyNet("tanh", scale, 0.25)
    with torch.no_grad():
        expected = net(torch.from_numpy(features)).numpy()
    np.testing.assert_allclose(net.export().forward(features), expected, rtol=0, atol=1e-12)


def test_lean_forward_equals_vectorised_and_builds_the_error_inputs(features):
    weights = random_weights()
    policy = NumpyPolicy(weights)
    for f in features[:5]:
        np.testing.assert_allclose(policy(f), weights.forward(f), rtol=0, atol=1e-13)

    rng = np.random.default_rng(2)
    x, x_ref0, u_ref0, goal0 = rng.normal(size=(4, 3))
    expected = weights.forward(np.concatenate([x - x_ref0, u_ref0, x - goal0]))
    np.testing.assert_allclose(policy.command(x, x_ref0, u_ref0, goal0), expected, atol=1e-13)
    np.testing.assert_array_equal(
        policy_features(x, x_ref0, u_ref0, goal0), np.concatenate([x - x_ref0, u_ref0, x - goal0])
    )


# ---------------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------------


def test_policy_file_round_trips_with_its_card(tmp_path, features):
    weights = random_weights()
    path = save_policy(tmp_path / "p.npz", weights, {"training": {"wall_time_s": 1.5}})
    loaded = load_policy(path)
    np.testing.assert_array_equal(loaded.forward(features), weights.forward(features))
    card = read_card(path)
    assert card["training"]["wall_time_s"] == 1.5
    import hashlib

    assert card["weights_sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert card_path(path) == tmp_path / "p.json"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.json", "p.npz"]  # no temporaries
    with np.load(path, allow_pickle=False) as archive:  # plain arrays only
        assert sorted(archive.files) == ["W1", "W2", "activation", "b1", "b2", "format"]


def write_arrays(path: Path, **changes) -> Path:
    arrays = random_weights().arrays()
    arrays.update(changes)
    for key in [k for k, v in arrays.items() if v is None]:
        del arrays[key]
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize(
    ("changes", "array"),
    [
        ({"W1": np.zeros((128, 8))}, "W1"),
        ({"W2": np.zeros((3, 64))}, "W2"),
        ({"b1": np.zeros((128, 1))}, "b1"),
        ({"b2": None}, "b2"),
        ({"b2": np.array([0.0, np.nan, 0.0])}, "b2"),
        ({"W1": np.zeros((128, 9), dtype=np.int64)}, "W1"),
        ({"activation": np.array("sigmoid")}, "activation"),
        ({"format": np.array("other-format")}, "format"),
        ({"extra": np.zeros(2)}, "extra"),
    ],
)
def test_mismatched_policy_file_names_the_file_and_array(tmp_path, changes, array):
    path = write_arrays(tmp_path / "bad.npz", **changes)
    with pytest.raises(InputError) as error:
        load_policy(path)
    assert str(path) in str(error.value)
    assert f"'{array}'" in str(error.value)


def test_corrupt_truncated_and_missing_policy_files_fail_clearly(tmp_path):
    good = save_policy(tmp_path / "good.npz", random_weights())
    data = good.read_bytes()
    cases = {
        "truncated.npz": data[: len(data) // 2],
        "garbage.npz": b"this is not a zip file at all" * 10,
        "empty.npz": b"",
    }
    for name, content in cases.items():
        path = tmp_path / name
        path.write_bytes(content)
        with pytest.raises(InputError, match=str(path)):
            load_policy(path)
    # A member whose bytes are damaged inside an intact archive.
    damaged = tmp_path / "damaged.npz"
    with zipfile.ZipFile(good) as source, zipfile.ZipFile(damaged, "w") as target:
        for item in source.infolist():
            content = source.read(item.filename)
            if item.filename == "W1.npy":
                content = content[:200]
            target.writestr(item, content)
    with pytest.raises(InputError, match="'W1'"):
        load_policy(damaged)
    with pytest.raises(InputError, match="not found"):
        load_policy(tmp_path / "absent.npz")


class _Payload:
    """Unpickling this would create the marker file."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.write_text, (self.marker, "executed"))


def test_pickled_object_array_is_refused_and_never_executed(tmp_path):
    marker = tmp_path / "marker.txt"
    payload = np.empty(1, dtype=object)
    payload[0] = _Payload(marker)
    path = tmp_path / "evil.npz"
    arrays = random_weights().arrays()
    arrays["W1"] = payload
    np.savez(path, **arrays)  # np.savez pickles object arrays
    with zipfile.ZipFile(path) as archive:  # the member really holds a pickle of the payload
        assert b"write_text" in archive.read("W1.npy")
    with pytest.raises(InputError, match="'W1'"):
        load_policy(path)
    assert not marker.exists()
    # A bare pickle renamed to .npz is refused too.
    bare = tmp_path / "bare.npz"
    bare.write_bytes(pickle.dumps(_Payload(marker)))
    with pytest.raises(InputError, match=str(bare)):
        load_policy(bare)
    assert not marker.exists()


def test_card_is_plain_json(tmp_path):
    path = save_policy(tmp_path / "p.npz", random_weights(), {"evaluation": {"x": [1, 2]}})
    assert json.loads(card_path(path).read_text())["evaluation"] == {"x": [1, 2]}
    assert str(np.load(path, allow_pickle=False)["format"]) == POLICY_FORMAT
