"""ONNX export of the MAPLES policy, for a controller outside Python (issue 15 item 5).

``maples-drake export-policy POLICY.npz --onnx OUT.onnx`` writes the network of
:mod:`maples_drake.policy.network` as an ONNX graph of three nodes:

    features (batch, 9) ─▶ Gemm(W1, b1) ─▶ Tanh | Relu ─▶ Gemm(W2, b2) ─▶ command (batch, 3)

- **Input** ``features``, shape ``(batch, 9)`` (``batch`` a dynamic axis): the raw SI errors
  ``[x − x_{d,0} (m), u_{d,0} (m/s), x − g*_0 (m)]`` in the world frame W, in the order of
  :data:`~maples_drake.policy.network.INPUT_NAMES`: ``x`` the measured tool position,
  ``x_{d,0}``/``u_{d,0}`` the operator reference (Kalman estimate) position and velocity now,
  ``g*_0`` the goal nearest to ``x_{d,0}``. No normalisation is left to the caller: training's
  input scale is folded into ``W1`` when the policy is saved.
- **Output** ``command``, shape ``(batch, 3)``: the tool's linear velocity ``u`` (m/s, frame W),
  *before* the safety stage, which must still run after it (speed box, planes, acceleration).

**Exporter.** torch's TorchScript exporter, ``torch.onnx.export(..., dynamo=False)``. Both torch
exporters work offline here with torch 2.13.0; the TorchScript one needs only the ``onnx`` package
(the dynamo one also ``onnxscript`` and ``onnx-ir``) and exports this network in about 2 s against
about 9 s for the dynamo one (both measured on the 2 shared cores), which keeps the CI test short.
Both give the same three nodes (Gemm, Tanh, Gemm) and the same numbers to 1e-15. torch marks the
TorchScript exporter deprecated (its DeprecationWarnings are silenced here); when a torch upgrade
removes it, switching is ``dynamo=True`` with ``dynamic_shapes`` and adding ``onnxscript`` to the
``onnx`` extra.

**Precision.** float64 by default, like the numpy forward: onnxruntime then agrees with
:meth:`PolicyWeights.forward` to about 1e-15 m/s, and the export is checked to 1e-6 m/s.
``--float32`` writes a float32 graph (what a C++ controller usually wants; float32 input and
output): its error is float32 rounding, about 1e-6 m/s measured on the shipped policy, and it is
checked against the worst-case rounding bound :func:`float32_error_bound` rather than 1e-6.

**The moving frame.** The graph is the network alone. For a goal moving at ``v̂`` (the selected
goal's velocity, :func:`~maples_drake.policy.network.goal_velocity_feature`; 0 for goals at rest)
the caller writes ``u_{d,0} − v̂`` in the second column block and adds ``v̂`` to the command, as
the blocks do (docs/policy_formats.md, '1. The formats').

**The conditioned policy** (format ``maples-policy-conditioned-2``): the same three nodes with
a ``(batch, 18)`` input, the nine errors (in the goal's frame) followed by ``x − ĝ_N`` (m, W; the
goal selected at the horizon's end), the goal velocity ``v̂`` (m/s, W) and the tuning ``[β/α (m), α (1/m), P/Q]``, in the order of
:data:`~maples_drake.policy.network.CONDITIONED_INPUT_NAMES`; the metadata names the source
format and the columns.

**Opset 17, IR version 8**: onnxruntime 1.12 or newer runs it. The model's ``doc_string``, its
``metadata_props`` (keys ``maples_drake.*``) and the graph's input/output ``doc_string`` carry the
layout and units, the source file's name and SHA-256 (the policy card's ``weights_sha256``).

Every export is run with onnxruntime (when installed) against the numpy forward on
:data:`CHECK_ROWS` random inputs before anything is written; the file is written atomically.
"""

from __future__ import annotations

import hashlib
import io
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from maples_drake.base.errors import InputError
from maples_drake.policy.network import (
    CONDITIONED_INPUT_NAMES,
    CONDITIONED_INPUT_SIZE,
    HIDDEN_SIZE,
    INPUT_NAMES,
    OUTPUT_SIZE,
    PolicyWeights,
    load_policy,
)

#: Names of the graph's input and output tensors and of its dynamic batch axis.
INPUT_NAME = "features"
OUTPUT_NAME = "command"
BATCH_AXIS = "batch"
#: Names of the three outputs, in order (m/s, frame W).
OUTPUT_NAMES = ("u_x", "u_y", "u_z")
INPUT_UNITS = ("m",) * 3 + ("m/s",) * 3 + ("m",) * 3
#: The conditioned policy's input units.
CONDITIONED_INPUT_UNITS = (*INPUT_UNITS, "m/s", "m/s", "m/s", "m", "1/m", "1")
OPSET = 17
#: Value of the ``maples_drake.format`` metadata entry.
ONNX_FORMAT = "maples-policy-onnx-1"
#: The export check: random inputs run with onnxruntime against the numpy forward.
CHECK_ROWS = 1000
#: Largest |onnxruntime − numpy| (m/s) a float64 export may have.
FLOAT64_TOLERANCE = 1e-6
#: Largest error of onnxruntime's float32 Tanh, in units of float32's unit roundoff 2^-24
#: (measured 5.5 on 3 million points in [−20, 20] with onnxruntime 1.32).
FLOAT32_TANH_ERROR_UNITS = 8.0

_INPUT_DOC = (
    f"{INPUT_NAME}: ({BATCH_AXIS}, 9) {{dtype}}, one row per query, the raw SI errors"
    " [x - x_d0 (m), u_d0 (m/s), x - g*_0 (m)] in the world frame: x the measured tool position,"
    " x_d0 and u_d0 the operator reference position and velocity now, g*_0 the goal nearest to"
    " x_d0 (for a goal moving at v: u_d0 - v, and add v to the command);"
    f" columns {','.join(INPUT_NAMES)}"
)
_CONDITIONED_INPUT_DOC = (
    f"{INPUT_NAME}: ({BATCH_AXIS}, 18) {{dtype}}, one row per query: the raw SI errors"
    " [x - x_d0 (m), u_d0 - v (m/s), x - g*_0 (m)] in the world frame, then x - g^_N (m; g^_N ="
    " g*_N - N dt v, the goal selected at the MPC's last knot), the goal velocity v"
    " (m/s: the selected goal's, from the MPC's knots 0..2, 0 where the selection changes; add"
    " it to the command) and the tuning [beta/alpha (m), alpha (1/m), P/Q]; columns"
    f" {','.join(CONDITIONED_INPUT_NAMES)}"
)
_OUTPUT_DOC = (
    f"{OUTPUT_NAME}: ({BATCH_AXIS}, 3) {{dtype}}, the tool's linear velocity command u (m/s) in"
    f" the world frame, columns {','.join(OUTPUT_NAMES)}; the safety stage (speed box, planes,"
    " acceleration limit) must still run after it"
)


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_policy` wrote and how it was checked.

    Attributes:
        path: the written ``.onnx`` file.
        dtype: "float64" or "float32".
        max_error: largest |onnxruntime − numpy forward| over the check inputs (m/s), or None
            when onnxruntime is not installed (the export was not run).
        tolerance: what ``max_error`` was allowed to be (m/s); None when not checked.
        rows: number of check inputs (run as one batch; the first 10 also one at a time).
        onnxruntime: onnxruntime's version ("" when not installed).
    """

    path: Path
    dtype: str
    max_error: float | None
    tolerance: float | None
    rows: int
    onnxruntime: str
    inputs: int = 9
    """The graph's input columns (9, or 18 for the conditioned policy)."""


def _import(name: str) -> Any:
    try:
        return __import__(name)
    except ImportError:
        raise InputError(
            f"export-policy needs the '{name}' package; install the onnx extra:"
            " pip install -c .ci/constraints.txt -e '.[onnx]'",
            source="arguments",
        ) from None


# ---------------------------------------------------------------------------------------------
# The graph
# ---------------------------------------------------------------------------------------------


def onnx_model_bytes(
    weights: PolicyWeights,
    *,
    float32: bool = False,
    source_name: str = "",
    source_sha256: str = "",
) -> bytes:
    """The serialised ONNX model of ``weights`` (see the module docstring for its layout).

    Args:
        weights: the policy.
        float32: a float32 graph instead of float64.
        source_name, source_sha256: the policy file's name and SHA-256, for the metadata.
    """
    import torch

    from maples_drake.learning.train import torch_module

    onnx = _import("onnx")
    dtype = torch.float32 if float32 else torch.float64
    module = torch_module(weights).to(dtype).eval()
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"torch\.onnx.*")
        warnings.filterwarnings("ignore", message=r".*legacy TorchScript-based ONNX export.*")
        warnings.filterwarnings("ignore", message=r"The feature will be removed.*")
        torch.onnx.export(
            module,
            (torch.zeros(1, weights.input_size, dtype=dtype),),
            buffer,
            dynamo=False,
            opset_version=OPSET,
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            dynamic_axes={INPUT_NAME: {0: BATCH_AXIS}, OUTPUT_NAME: {0: BATCH_AXIS}},
            do_constant_folding=True,
        )
    model = onnx.load_from_string(buffer.getvalue())
    _name_parts(model, weights.activation)
    _describe(model, weights, "float32" if float32 else "float64", source_name, source_sha256)
    onnx.checker.check_model(model, full_check=True)
    return model.SerializeToString()


def _name_parts(model: Any, activation: str) -> None:
    """Readable names: initializers W1, b1, W2, b2; nodes layer1, activation, layer2; the
    intermediate tensors pre_activation and hidden."""
    graph = model.graph
    kinds = [node.op_type for node in graph.node]
    expected = ["Gemm", "Tanh" if activation == "tanh" else "Relu", "Gemm"]
    if kinds != expected:  # a torch upgrade changed the export: fail loudly, write nothing
        raise RuntimeError(f"ONNX export: nodes {kinds}, expected {expected}")
    renames = {}
    for node, layer in ((graph.node[0], "1"), (graph.node[2], "2")):
        renames[node.input[1]] = f"W{layer}"
        renames[node.input[2]] = f"b{layer}"
    for tensor in graph.initializer:
        tensor.name = renames[tensor.name]
    renames[graph.node[0].output[0]] = "pre_activation"  # W1 f + b1, (batch, 128)
    renames[graph.node[1].output[0]] = "hidden"  # (batch, 128)
    for node, name in zip(graph.node, ("layer1", "activation", "layer2"), strict=True):
        node.name = name
        node.input[:] = [renames.get(value, value) for value in node.input]
        node.output[:] = [renames.get(value, value) for value in node.output]


def _describe(model: Any, weights: PolicyWeights, dtype: str, name: str, sha256: str) -> None:
    """The layout and units in the model's doc strings and metadata."""
    from maples_drake import __version__

    model.graph.name = "maples_policy"
    input_doc = _CONDITIONED_INPUT_DOC if weights.conditioned else _INPUT_DOC
    model.graph.input[0].doc_string = input_doc.format(dtype=dtype)
    model.graph.output[0].doc_string = _OUTPUT_DOC.format(dtype=dtype)
    layers = f"{weights.input_size},{HIDDEN_SIZE},{OUTPUT_SIZE}"
    model.doc_string = (
        f"MAPLES shared-autonomy policy (maples-drake {__version__}):"
        f" command = W2 {weights.activation}(W1 features + b1) + b2, layers {layers}.\n"
        f"Input {input_doc.format(dtype=dtype)}.\n"
        f"Output {_OUTPUT_DOC.format(dtype=dtype)}.\n"
        f"Source: {name or 'in memory'} (sha256 {sha256 or 'n/a'})."
    )
    graph_io = {
        "format": ONNX_FORMAT,
        "input": INPUT_NAME,
        "input_shape": f"{BATCH_AXIS},{weights.input_size}",
        "input_columns": ",".join(weights.input_names),
        "input_units": ",".join(CONDITIONED_INPUT_UNITS if weights.conditioned else INPUT_UNITS),
        "output": OUTPUT_NAME,
        "output_shape": f"{BATCH_AXIS},{OUTPUT_SIZE}",
        "output_columns": ",".join(OUTPUT_NAMES),
        "output_units": ",".join(("m/s",) * OUTPUT_SIZE),
        "frame": "world (robot base), z up",
        "dtype": dtype,
        "activation": weights.activation,
        "layers": layers,
        "after": "run the safety stage (speed box, planes, acceleration limit) on the command",
        "source": name,
        "source_sha256": sha256,
        "source_format": weights.format,
        "version": __version__,
    }
    del model.metadata_props[:]
    for key, value in graph_io.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = f"maples_drake.{key}", value


# ---------------------------------------------------------------------------------------------
# The check
# ---------------------------------------------------------------------------------------------


def check_features(rows: int = CHECK_ROWS, seed: int = 0, size: int = 9) -> np.ndarray:
    """(rows, size) inputs for the export check: uniform in ±1 m and ±1 m/s (twice the workspace's
    usual errors and the speed limit), the first row zero; for the conditioned policy
    (``size`` 18) its tuning columns uniform over twice its usual ranges (β/α 0..0.4 m, α
    0..200 /m, P/Q 0..10)."""
    features = np.random.default_rng(seed).uniform(-1.0, 1.0, (rows, size))
    if size == CONDITIONED_INPUT_SIZE:
        features[:, 15:] = (features[:, 15:] + 1.0) * np.array([0.2, 100.0, 5.0])
    features[0] = 0.0
    return features


def float32_error_bound(weights: PolicyWeights, features: np.ndarray) -> np.ndarray:
    """Worst-case |float32 graph − exact forward| (m/s) per row, (B, 3), for features (B, 9)
    that are float32 numbers.

    Rounding of weights, sums and products to float32 (unit roundoff ``ε = 2^-24``, a sum of
    ``n`` products off by at most ``γ_n Σ|a||b|``, ``γ_n = nε / (1 − nε)``), the activation's
    slope at most 1 and onnxruntime's Tanh off by at most
    :data:`FLOAT32_TANH_ERROR_UNITS` ``ε``:

        e_h = γ_{12} (|W1| |f| + |b1|) + e_tanh                 (B, 128)
        e_u = |W2| e_h + γ_{131} (|W2| (|h| + e_h) + |b2|)     (B, 3)
    """
    eps = 2.0**-24

    def gamma(n: int) -> float:
        return n * eps / (1.0 - n * eps)

    f = np.abs(features)
    z = features @ weights.W1.T + weights.b1
    h = np.tanh(z) if weights.activation == "tanh" else np.maximum(z, 0.0)
    e_act = FLOAT32_TANH_ERROR_UNITS * eps if weights.activation == "tanh" else 0.0
    e_h = gamma(weights.input_size + 3) * (f @ np.abs(weights.W1).T + np.abs(weights.b1)) + e_act
    W2 = np.abs(weights.W2)
    return e_h @ W2.T + gamma(HIDDEN_SIZE + 3) * ((np.abs(h) + e_h) @ W2.T + np.abs(weights.b2))


def check_model(
    model: bytes, weights: PolicyWeights, *, float32: bool = False, rows: int = CHECK_ROWS
) -> tuple[float, float]:
    """Run ``model`` with onnxruntime on :func:`check_features` (as one batch, and the first 10
    rows one at a time) against :meth:`PolicyWeights.forward`.

    Returns:
        ``(max_error, tolerance)`` in m/s: the tolerance is :data:`FLOAT64_TOLERANCE`, or for a
        float32 graph the largest :func:`float32_error_bound` over the inputs' rows.
    Raises:
        ImportError: onnxruntime is not installed.
        RuntimeError: an output's error exceeds its tolerance (the export is wrong).
    """
    import onnxruntime

    session = onnxruntime.InferenceSession(model, providers=["CPUExecutionProvider"])
    features = check_features(rows, size=weights.input_size)
    if float32:
        features = features.astype(np.float32)
    expected = weights.forward(features.astype(float))  # (rows, 3), float64
    got = session.run([OUTPUT_NAME], {INPUT_NAME: features})[0]
    singles = [session.run([OUTPUT_NAME], {INPUT_NAME: row[None]})[0][0] for row in features[:10]]
    error = np.abs(
        np.concatenate([got, np.array(singles)]) - np.concatenate([expected, expected[:10]])
    )
    bound = (
        float32_error_bound(weights, features.astype(float))
        if float32
        else np.full(expected.shape, FLOAT64_TOLERANCE)
    )
    bound = np.concatenate([bound, bound[:10]])
    if not np.all(error <= bound):
        raise RuntimeError(
            f"ONNX export: onnxruntime differs from the numpy forward by {error.max():.3g} m/s"
        )
    return float(error.max()), float(bound.max())


# ---------------------------------------------------------------------------------------------
# The file
# ---------------------------------------------------------------------------------------------


def _check_output_path(out: Path) -> None:
    if out.suffix.lower() != ".onnx":
        raise InputError(
            f"the output file must end in .onnx, got {out.suffix or 'none'!r}", source=out
        )
    if out.is_dir():
        raise InputError("the output is a directory, not a file", source=out)
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"cannot write here: {parent} is not a directory", source=out)
            break


def export_policy(
    policy: str | Path, out: str | Path, *, float32: bool = False, check: bool = True
) -> ExportResult:
    """Write the policy file ``policy`` (``.npz``) as the ONNX graph ``out`` (``.onnx``).

    The graph is built and checked in memory (``check``: with onnxruntime, if installed), then
    written atomically; missing parent directories are created.

    Raises:
        InputError: naming the file when the policy file is missing, corrupt or malformed, the
            output does not end in ``.onnx``, is a directory or cannot be written, the policy is
            a yaw policy (not supported yet), or the ``onnx`` package is missing. Nothing is
            written then.
    """
    from maples_drake.base.files import atomic_write_bytes

    policy, out = Path(policy), Path(out)
    _check_output_path(out)
    weights = load_policy(policy)
    if weights.yaw:
        raise InputError(
            "a yaw policy (12 inputs, 4 outputs): ONNX export writes the position policy's"
            " layout only",
            source=policy,
        )
    model = onnx_model_bytes(
        weights,
        float32=float32,
        source_name=policy.name,
        source_sha256=hashlib.sha256(policy.read_bytes()).hexdigest(),
    )
    max_error = tolerance = None
    version = ""
    if check:
        try:
            import onnxruntime
        except ImportError:
            pass
        else:
            version = onnxruntime.__version__
            max_error, tolerance = check_model(model, weights, float32=float32)
    created = [parent for parent in reversed(out.parents) if not parent.exists()]
    try:
        for directory in created:
            directory.mkdir()
        atomic_write_bytes(out, model)
    except OSError as error:
        for directory in reversed(created):
            if directory.is_dir():
                directory.rmdir()
        raise InputError(
            f"cannot write the ONNX file: {error.strerror or error}", source=out
        ) from None
    return ExportResult(
        path=out,
        dtype="float32" if float32 else "float64",
        max_error=max_error,
        tolerance=tolerance,
        rows=CHECK_ROWS if max_error is not None else 0,
        onnxruntime=version,
        inputs=weights.input_size,
    )


def summary(result: ExportResult, policy: str | Path) -> str:
    """The command line's report of an export."""
    lines = [
        f"{result.path}: {policy} as ONNX opset {OPSET}, {result.dtype}",
        f"  input '{INPUT_NAME}' ({BATCH_AXIS}, {result.inputs}): [x - x_d0 (m), u_d0 (m/s),"
        f" x - g*_0 (m){result.inputs == CONDITIONED_INPUT_SIZE and ', x - g^_N (m), goal velocity (m/s), beta/alpha (m), alpha (1/m), P/Q' or ''}]",
        f"  output '{OUTPUT_NAME}' ({BATCH_AXIS}, 3): tool velocity u (m/s); run the safety stage"
        " after it",
    ]
    if result.max_error is None:
        lines.append("  not run: onnxruntime is not installed (pip install -e '.[onnx]')")
    else:
        lines.append(
            f"  onnxruntime {result.onnxruntime} matches the numpy forward to"
            f" {result.max_error:.2g} m/s on {result.rows} random inputs (one batch, 10 also"
            f" row by row; allowed {result.tolerance:.2g})"
        )
    return "\n".join(lines)


__all__ = [
    "BATCH_AXIS",
    "INPUT_NAME",
    "OUTPUT_NAME",
    "ExportResult",
    "check_model",
    "export_policy",
    "float32_error_bound",
    "onnx_model_bytes",
    "summary",
]
