"""ONNX export of the policy (issue 15 item 5): ``maples-drake export-policy POLICY --onnx OUT``.

- the shipped policy and random tanh/ReLU policies, exported, run with onnxruntime on thousands of
  random inputs (one batch, single rows, and hypothesis-drawn batches) and agree with the numpy
  forward (``PolicyWeights.forward`` and the run-time ``NumpyPolicy``) to 1e-6 m/s;
- the float32 export stays within a worst-case float32 rounding bound written out here;
- the graph's tensors are named ``features`` (batch, 9) and ``command`` (batch, 3) with a dynamic
  batch axis, and its metadata give the layout, units and the source file's SHA-256;
- bad input (missing/corrupt policy, wrong suffix, unwritable output) exits 2 with one line on
  stderr naming the file, and leaves nothing written.

Skipped as a whole where onnx/onnxruntime are not installed (the ``onnx`` extra; ``.ci/setup``
installs it, so CI runs these tests).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

onnx = pytest.importorskip("onnx", reason="onnx is not installed (pip install -e '.[onnx]')")
ort = pytest.importorskip(
    "onnxruntime", reason="onnxruntime is not installed (pip install -e '.[onnx]')"
)

from maples_drake.apps.cli import main  # noqa: E402
from maples_drake.policy.network import (  # noqa: E402
    INPUT_NAMES,
    NumpyPolicy,
    PolicyWeights,
    load_policy,
    save_policy,
)

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "models" / "policy" / "maples_policy.npz"
TOLERANCE = 1e-6  # m/s, absolute


def random_weights(seed: int, activation: str) -> PolicyWeights:
    rng = np.random.default_rng(seed)
    return PolicyWeights(
        W1=rng.standard_normal((128, 9)) * 3.0,
        b1=rng.standard_normal(128),
        W2=rng.standard_normal((3, 128)) * 0.1,
        b2=rng.standard_normal(3) * 0.1,
        activation=activation,
    )


def export(policy: Path, out: Path, *extra: str) -> Path:
    assert main(["export-policy", str(policy), "--onnx", str(out), *extra]) == 0
    return out


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> dict[str, tuple[PolicyWeights, Path]]:
    """Policy name -> (weights, its exported .onnx), each exported through the command line."""
    folder = tmp_path_factory.mktemp("onnx")
    out = {"shipped": (load_policy(SHIPPED), export(SHIPPED, folder / "shipped.onnx"))}
    for seed, activation in ((3, "tanh"), (4, "relu")):
        weights = random_weights(seed, activation)
        policy = save_policy(folder / f"random_{activation}.npz", weights)
        out[f"random_{activation}"] = (
            weights,
            export(policy, folder / f"random_{activation}.onnx"),
        )
    return out


@pytest.fixture(scope="module")
def sessions(exported) -> dict[str, tuple[PolicyWeights, object]]:
    return {
        name: (weights, ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]))
        for name, (weights, path) in exported.items()
    }


def random_features(rows: int, seed: int) -> np.ndarray:
    """(rows, 9): typical errors (0.1 m, 0.1 m/s), the whole workspace (±1), saturating ones
    (±20) and exact zeros."""
    rng = np.random.default_rng(seed)
    quarter = rows // 4
    features = np.concatenate(
        [
            rng.normal(scale=0.1, size=(quarter, 9)),
            rng.uniform(-1.0, 1.0, (quarter, 9)),
            rng.uniform(-20.0, 20.0, (quarter, 9)),
            np.where(rng.random((rows - 3 * quarter, 9)) < 0.5, 0.0, rng.normal(size=(1, 9))),
        ]
    )
    return features


# ---------------------------------------------------------------------------------------------
# Numbers
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["shipped", "random_tanh", "random_relu"])
def test_batch_matches_numpy_forward(sessions, name):
    weights, session = sessions[name]
    features = random_features(4000, seed=11)  # (4000, 9)
    (command,) = session.run(["command"], {"features": features})
    assert command.shape == (4000, 3) and command.dtype == np.float64
    np.testing.assert_allclose(command, weights.forward(features), rtol=0, atol=TOLERANCE)


@pytest.mark.parametrize("name", ["shipped", "random_tanh", "random_relu"])
def test_single_rows_match_the_run_time_forward(sessions, name):
    weights, session = sessions[name]
    policy = NumpyPolicy(weights)
    for row in random_features(1000, seed=12):
        (command,) = session.run(["command"], {"features": row[None]})  # (1, 9) -> (1, 3)
        np.testing.assert_allclose(command[0], policy(row), rtol=0, atol=TOLERANCE)


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    name=st.sampled_from(["shipped", "random_tanh", "random_relu"]),
    features=st.integers(1, 32).flatmap(
        lambda rows: arrays(
            np.float64,
            (rows, 9),
            elements=st.floats(-50.0, 50.0, allow_nan=False, allow_subnormal=False),
        )
    ),
)
def test_any_batch_matches_numpy_forward(sessions, name, features):
    weights, session = sessions[name]
    (command,) = session.run(["command"], {"features": features})
    np.testing.assert_allclose(command, weights.forward(features), rtol=0, atol=TOLERANCE)


def float32_bound(weights: PolicyWeights, features: np.ndarray) -> np.ndarray:
    """Worst-case float32 rounding of W2 σ(W1 f + b1) + b2 for float32 inputs f, (B, 3).

    Each stored weight and each sum of n terms is off by at most γ_n Σ|terms| (γ_n = n ε /
    (1 − n ε), ε = 2^-24, Higham's bound; one more term for the rounded weights), σ has slope
    ≤ 1 and onnxruntime's float32 Tanh is off by at most 8 ε (5.5 ε measured on 3 million points).
    """
    eps = 2.0**-24
    gamma = lambda n: n * eps / (1 - n * eps)  # noqa: E731
    a = np.abs
    z = features @ weights.W1.T + weights.b1  # (B, 128), exact enough in float64
    h = np.tanh(z) if weights.activation == "tanh" else np.maximum(z, 0.0)
    e_z = gamma(9 + 3) * (a(features) @ a(weights.W1).T + a(weights.b1))
    e_h = e_z + (8 * eps if weights.activation == "tanh" else 0.0)
    return e_h @ a(weights.W2).T + gamma(128 + 3) * ((a(h) + e_h) @ a(weights.W2).T + a(weights.b2))


@pytest.mark.parametrize("name", ["shipped", "random_tanh"])
def test_float32_export_within_rounding(tmp_path, name):
    weights = load_policy(SHIPPED) if name == "shipped" else random_weights(3, "tanh")
    policy = save_policy(tmp_path / "policy.npz", weights)
    session = ort.InferenceSession(str(export(policy, tmp_path / "p32.onnx", "--float32")))
    assert session.get_inputs()[0].type == "tensor(float)"
    features = random_features(4000, seed=13).astype(np.float32)
    (command,) = session.run(["command"], {"features": features})
    assert command.dtype == np.float32
    exact = weights.forward(features.astype(np.float64))
    error = np.abs(command - exact)
    assert np.all(error <= float32_bound(weights, features.astype(np.float64)))
    # The bound is worst case; the error itself is float32-sized on the workspace's inputs.
    assert error[:2000].max() < 1e-5


# ---------------------------------------------------------------------------------------------
# The graph
# ---------------------------------------------------------------------------------------------


def test_graph_names_shapes_and_metadata(exported):
    weights, path = exported["shipped"]
    model = onnx.load(str(path))
    onnx.checker.check_model(model, full_check=True)
    (graph_in,), (graph_out,) = model.graph.input, model.graph.output
    assert (graph_in.name, graph_out.name) == ("features", "command")
    for value, width in ((graph_in, 9), (graph_out, 3)):
        tensor = value.type.tensor_type
        assert tensor.elem_type == onnx.TensorProto.DOUBLE
        batch, size = tensor.shape.dim
        assert batch.dim_param == "batch" and not batch.HasField("dim_value")
        assert size.dim_value == width
    assert [op.version for op in model.opset_import if op.domain in ("", "ai.onnx")] == [17]
    assert [node.op_type for node in model.graph.node] == ["Gemm", "Tanh", "Gemm"]
    stored = {t.name: onnx.numpy_helper.to_array(t) for t in model.graph.initializer}
    for name in ("W1", "b1", "W2", "b2"):
        np.testing.assert_array_equal(stored[name], getattr(weights, name))

    session = ort.InferenceSession(str(path))
    (given,), (returned,) = session.get_inputs(), session.get_outputs()
    assert (given.name, given.shape, given.type) == ("features", ["batch", 9], "tensor(double)")
    assert (returned.name, returned.shape) == ("command", ["batch", 3])

    meta = session.get_modelmeta().custom_metadata_map
    assert meta["maples_drake.input_columns"].split(",") == list(INPUT_NAMES)
    assert meta["maples_drake.input_units"] == "m,m,m,m/s,m/s,m/s,m,m,m"
    assert meta["maples_drake.output_units"] == "m/s,m/s,m/s"
    assert meta["maples_drake.dtype"] == "float64"
    card = json.loads(SHIPPED.with_suffix(".json").read_text())
    sha256 = hashlib.sha256(SHIPPED.read_bytes()).hexdigest()
    assert meta["maples_drake.source_sha256"] == sha256 == card["weights_sha256"]
    for text in (model.doc_string, graph_in.doc_string, graph_out.doc_string):
        assert "m/s" in text
    assert "safety stage" in model.doc_string and "safety stage" in graph_out.doc_string


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------


def files_under(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def corrupt_policy(folder: Path) -> Path:
    path = folder / "corrupt.npz"
    path.write_bytes(SHIPPED.read_bytes()[:700])  # truncated archive
    return path


def wrong_shape_policy(folder: Path) -> Path:
    arrays = dict(np.load(SHIPPED))
    arrays["W1"] = arrays["W1"][:, :8]
    path = folder / "shape.npz"
    np.savez(path, **arrays)
    return path


BAD = {
    "missing policy": (lambda d: d / "absent.npz", lambda d: d / "out.onnx", "absent.npz"),
    "corrupt policy": (corrupt_policy, lambda d: d / "out.onnx", "corrupt.npz"),
    "wrong shape": (wrong_shape_policy, lambda d: d / "out.onnx", "shape.npz"),
    "wrong suffix": (lambda d: SHIPPED, lambda d: d / "out.onx", "out.onx"),
    "output is a folder": (lambda d: SHIPPED, lambda d: d / "existing.onnx", "existing.onnx"),
    "parent is a file": (lambda d: SHIPPED, lambda d: d / "existing.onnx" / "x.onnx", "x.onnx"),
}


@pytest.mark.parametrize("case", BAD)
def test_bad_input_exits_2_naming_the_file(tmp_path, capsys, case):
    make_policy, make_out, named = BAD[case]
    if case == "output is a folder":
        (tmp_path / "existing.onnx").mkdir()
    if case == "parent is a file":
        (tmp_path / "existing.onnx").write_bytes(b"keep me")
    (tmp_path / "old.onnx").write_bytes(b"an earlier export")
    policy, out = make_policy(tmp_path), make_out(tmp_path)
    before = files_under(tmp_path)
    assert main(["export-policy", str(policy), "--onnx", str(out)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and named in lines[0] and lines[0].startswith("maples-drake: error:")
    assert captured.out == ""
    assert files_under(tmp_path) == before  # nothing written, nothing left behind


def test_unwritable_output_exits_2(capsys):
    """sysfs refuses new files, also to root."""
    out = Path("/sys/maples_drake_policy.onnx")
    assert main(["export-policy", str(SHIPPED), "--onnx", str(out)]) == 2
    line = capsys.readouterr().err.strip()
    assert str(out) in line and "cannot write" in line and "\n" not in line
    assert not out.exists()


def test_failed_write_removes_created_folders(tmp_path, capsys, monkeypatch):
    """A disk-full write into a folder the export had to create leaves neither file nor folder."""
    import maples_drake.base.files

    def disk_full(path, data):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(maples_drake.base.files, "atomic_write_bytes", disk_full)
    out = tmp_path / "new" / "deeper" / "policy.onnx"
    assert main(["export-policy", str(SHIPPED), "--onnx", str(out)]) == 2
    line = capsys.readouterr().err.strip()
    assert "No space left" in line and str(out) in line
    assert list(tmp_path.iterdir()) == []


def test_missing_onnx_argument_exits_2(capsys):
    assert main(["export-policy", str(SHIPPED)]) == 2
    assert "--onnx" in capsys.readouterr().err
