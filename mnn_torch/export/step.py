"""The single-step network for control loops: ONNX, TorchScript and a lean numpy step.

A control loop queries the MNN one sample at a time (paper section 4, E2/E3:
the network inside a position-control scheme), carrying the memory state from
one call to the next. The exported graphs are therefore :meth:`MNN.step` with
the state as explicit inputs and outputs, so the caller owns it:

    inputs   u           (B, n_in)    raw input at time k: the task coordinates
                                      (planar x1, x2; position x, y, z; pose
                                      x, y, z, R[:, 0], R[:, 1]), then z_1..z_r
             vm{c}       (B, NBC(c))  memory output Vm^c(k-1), c = 0..NBCC
             v{c}        (B, NBC(c))  layer output  V^c(k-1),  c = 0..NBCC
                                      (and c = N, the output layer, with model.output_memory)
    outputs  y           (B, n_out)   raw output at time k: q_1..q_n (rad)
             vm{c}_next  (B, NBC(c))  Vm^c(k)
             v{c}_next   (B, NBC(c))  V^c(k)

in the order u, vm0, v0, vm1, v1, ... (the order of ``MNN.init_state``). The
state is in the network's normalised units; start a sequence with zeros and
feed every ``*_next`` back as the matching input. B is a dynamic axis. A
:class:`~mnn_torch.nn.model.StaticMLP` has no state: just ``u -> y``.
:func:`io_names` gives the names for a model.

:class:`NumpyStep` is the same step in plain numpy with the output
de-normalisation folded into the last layer's weights: a handful of small
array operations per call, for loops where torch's per-operator overhead
(tens of microseconds at B = 1) is too much. It takes and returns the state
tuple of ``MNN.step`` (as numpy arrays).

Every exported file carries the metadata a user needs to call it correctly
(:func:`export_metadata`: the arm's lengths and weights, the home posture,
the trained region and z range, the q0 mode, the normalisation, the model
sizes and the mnn-torch version): the ONNX metadata property ``mnn_meta``,
the TorchScript extra file ``mnn_meta.json``, the numpy ``.npz`` array
``meta`` (:attr:`NumpyStep.meta`), each as one JSON object.

A seeded network (its input the coding of a seed posture and a target) is
exported by :mod:`mnn_torch.export.seeded` instead: inputs x, z and seed,
output q, the coding inside the file.
"""

from __future__ import annotations

import copy
import io
import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np
import torch
from torch import Tensor, nn

from ..io import atomic_write
from ..nn.model import ACTIVATIONS, GATE_TIE, MNN, StaticMLP

__all__ = [
    "EXTENSIONS",
    "FORMATS",
    "ExportError",
    "ExportInfo",
    "StepModule",
    "NumpyStep",
    "check_export",
    "io_names",
    "export_metadata",
    "format_for",
    "export_model",
    "export_onnx",
    "export_torchscript",
    "onnx_session",
    "run_onnx_sequence",
    "run_torch_sequence",
]

FORMATS = ("onnx", "torchscript", "numpy")
#: The file extensions of each format (the first is the usual one).
EXTENSIONS = {"onnx": (".onnx",), "torchscript": (".pt", ".ts", ".torchscript"), "numpy": (".npz",)}


def format_for(path: str | Path) -> str:
    """The export format a file name's extension stands for (ExportError if none)."""
    suffix = Path(path).suffix.lower()
    for fmt, exts in EXTENSIONS.items():
        if suffix in exts:
            return fmt
    known = ", ".join(f"{e} ({f})" for f, exts in EXTENSIONS.items() for e in exts)
    raise ExportError(f"{path}: unknown export extension {suffix!r}; use {known}")


#: The dtypes of an ONNX or TorchScript export.
DTYPES = {"float32": torch.float32, "float64": torch.float64}


class ExportError(RuntimeError):
    """The model cannot be exported or checked (missing optional package, bad format)."""


def export_metadata(model: nn.Module, info: Optional[dict] = None) -> dict:
    """What a user of an exported step needs besides the weights, as JSON-able data.

    ``info``: the checkpoint's info (its training set's metadata gives the
    arm, home, region, z range and q0 mode); without it only the model part.
    """
    from .. import __version__

    f = lambda t: t.detach().cpu().double().tolist()  # noqa: E731
    meta = {
        "mnn_torch_version": __version__,
        "model": model.config(),
        "normalisation": {"in_mean": f(model.in_mean), "in_std": f(model.in_std),
                          "out_mean": f(model.out_mean), "out_std": f(model.out_std)},
    }
    train_meta = ((info or {}).get("dataset") or {}).get("train") or {}
    for key in ("arm", "home", "region", "z_range", "q0_mode"):
        if key in train_meta:
            meta[key] = train_meta[key]
    return meta


def _check_model(model: nn.Module) -> None:
    if not isinstance(model, (MNN, StaticMLP)):
        raise ExportError(f"export supports MNN and StaticMLP models, not {type(model).__name__}")


def io_names(model: nn.Module) -> Tuple[List[str], List[str]]:
    """(input names, output names) of the exported step, in graph order."""
    _check_model(model)
    state = []
    if isinstance(model, MNN):
        for c in range(len(model.stages)):
            state += [f"vm{c}", f"v{c}"]
        if model.output_memory:
            state += [f"vm{len(model.stages)}", f"v{len(model.stages)}"]
    return ["u", *state], ["y", *[f"{s}_next" for s in state]]


class StepModule(nn.Module):
    """``forward(u, *state) -> (y, *new_state)``: :meth:`MNN.step` with a flat signature."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        _check_model(model)
        self.model = model

    def forward(self, u: Tensor, *state: Tensor):
        y, new_state = self.model.step(u, tuple(state))
        return (y, *new_state)


@dataclass
class ExportInfo:
    """What was written: the file, the format, dtype, and the graph's inputs/outputs."""

    path: str
    format: str
    dtype: str
    inputs: List[str]
    outputs: List[str]
    shapes: dict = field(default_factory=dict)
    check_max_abs_diff: Optional[float] = None
    check_steps: Optional[int] = None
    meta: Optional[dict] = None
    #: seeded exports: the seeds (one target each) the check compared (check_steps is a sequence's)
    check_targets: Optional[int] = None

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def cpu_copy(model: nn.Module, dtype: str) -> nn.Module:
    """The model as every export writes it: a CPU copy in ``dtype``, in eval mode, without gradients."""
    if dtype not in DTYPES:
        raise ExportError(f"dtype must be one of {sorted(DTYPES)}, got {dtype!r}")
    m = copy.deepcopy(model).to(device="cpu", dtype=DTYPES[dtype]).eval()
    for p in m.parameters():
        p.requires_grad_(False)
    return m


def _example(model: nn.Module, batch: int, dtype: torch.dtype):
    u = torch.zeros(batch, model.n_in, dtype=dtype)
    return (u, *model.init_state(batch, dtype, torch.device("cpu")))


def _shapes(model: nn.Module) -> dict:
    ins, outs = io_names(model)
    sizes = [model.n_in]
    if isinstance(model, MNN):
        for c in range(len(model.stages)):
            sizes += [model.sizes[c], model.sizes[c]]
        if model.output_memory:
            sizes += [model.n_out, model.n_out]
    shapes = {name: ["B", s] for name, s in zip(ins, sizes)}
    shapes.update({name: ["B", s] for name, s in zip(outs, [model.n_out] + sizes[1:])})
    return shapes


def _doc(model: nn.Module) -> str:
    ins, outs = io_names(model)
    return (
        "mnn-torch single-step network (Daachi et al., ICAR 2003). "
        f"inputs {ins}, outputs {outs}; u = (task coordinates, z...) raw ({model.n_in}), y = q (rad, {model.n_out}); "
        "state in normalised units, zeros at a sequence start, feed *_next back."
    )


def export_onnx(model: nn.Module, path: str | Path, dtype: str = "float32", opset: int = 17, meta: Optional[dict] = None) -> ExportInfo:
    """Write the step as an ONNX graph (TorchScript-based exporter, dynamic batch)."""
    m = cpu_copy(model, dtype)
    ins, outs = io_names(m)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    axes = {name: {0: "B"} for name in ins + outs}
    try:
        import onnx
        from onnx import helper
    except ImportError:
        raise ExportError("ONNX export needs the optional extra: pip install 'mnn-torch[onnx]' (onnx is not installed)") from None
    with warnings.catch_warnings():
        # torch >= 2.9 calls this exporter legacy; the new one needs onnxscript.
        warnings.simplefilter("ignore", category=DeprecationWarning)
        warnings.simplefilter("ignore", category=FutureWarning)
        buffer = io.BytesIO()
        torch.onnx.export(
            StepModule(m),
            _example(m, 2, DTYPES[dtype]),
            buffer,
            input_names=ins,
            output_names=outs,
            dynamic_axes=axes,
            opset_version=opset,
            dynamo=False,
        )
    proto = onnx.load_model_from_string(buffer.getvalue())
    # The exporter drops inputs the graph does not read (V^c(k-1) when the
    # memory delay is 0); declare them again so every model has the same
    # signature: u and every state tensor in, y and every new state out.
    have = {vi.name: vi for vi in proto.graph.input}
    elem = onnx.TensorProto.FLOAT if dtype == "float32" else onnx.TensorProto.DOUBLE
    shapes = _shapes(m)
    inputs = [have[name] if name in have else helper.make_tensor_value_info(name, elem, shapes[name]) for name in ins]
    del proto.graph.input[:]
    proto.graph.input.extend(inputs)
    proto.doc_string = _doc(m)
    entry = proto.metadata_props.add()
    entry.key, entry.value = "mnn_io", json.dumps({"inputs": ins, "outputs": outs, "model": m.config()})
    if meta is not None:
        entry = proto.metadata_props.add()
        entry.key, entry.value = "mnn_meta", json.dumps(meta)
    onnx.checker.check_model(proto)
    atomic_write(path, lambda f: f.write(proto.SerializeToString()))
    return ExportInfo(str(path), "onnx", dtype, ins, outs, _shapes(m), meta=meta)


def export_torchscript(model: nn.Module, path: str | Path, dtype: str = "float32", meta: Optional[dict] = None) -> ExportInfo:
    """Write the step as a traced TorchScript module (``torch.jit.load`` it; same I/O order)."""
    m = cpu_copy(model, dtype)
    ins, outs = io_names(m)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad(), warnings.catch_warnings():
        # torch.jit is deprecated in torch >= 2.9 but still the portable format.
        warnings.simplefilter("ignore", category=DeprecationWarning)
        warnings.simplefilter("ignore", category=FutureWarning)
        traced = torch.jit.trace(StepModule(m), _example(m, 2, DTYPES[dtype]), check_trace=False)
    io_meta = json.dumps({"inputs": ins, "outputs": outs, "model": m.config(), "doc": _doc(m)})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=DeprecationWarning)
        warnings.simplefilter("ignore", category=FutureWarning)
        extra = {"mnn_io.json": io_meta} if meta is None else {"mnn_io.json": io_meta, "mnn_meta.json": json.dumps(meta)}
        atomic_write(path, lambda f: torch.jit.save(traced, f, _extra_files=extra))
    return ExportInfo(str(path), "torchscript", dtype, ins, outs, _shapes(m), meta=meta)


def export_model(model: nn.Module, fmt: str, path: str | Path, dtype: str = "float32", meta: Optional[dict] = None) -> ExportInfo:
    """Dispatch on ``fmt`` in :data:`FORMATS`; ``meta`` (e.g. :func:`export_metadata`) goes into the file."""
    if fmt == "onnx":
        return export_onnx(model, path, dtype, meta=meta)
    if fmt == "torchscript":
        return export_torchscript(model, path, dtype, meta=meta)
    if fmt == "numpy":
        step = NumpyStep.from_model(model)
        step.meta = meta
        step.save(path)
        ins, outs = io_names(model)
        return ExportInfo(str(path), "numpy", "float64", ins, outs, _shapes(model), meta=meta)
    raise ExportError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")


# ------------------------------------------------------------------ checking
def onnx_session(path: str | Path):
    """An onnxruntime CPU session for an exported file (clear error if onnxruntime is missing)."""
    try:
        import onnxruntime as ort
    except ImportError:
        raise ExportError(
            "onnxruntime is not installed (optional extra): pip install 'mnn-torch[onnx]'"
        ) from None
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])


def _drive(model: nn.Module, steps: int, batch: int, seed: int) -> np.ndarray:
    """A smooth random input sequence (steps, batch, n_in) in the range of the training inputs."""
    rng = np.random.default_rng(seed)
    mean = model.in_mean.detach().cpu().double().numpy()
    std = model.in_std.detach().cpu().double().numpy()
    walk = np.cumsum(rng.normal(0.0, 0.2, (steps, batch, model.n_in)), axis=0)
    return mean + std * np.tanh(walk + rng.normal(0.0, 0.5, (1, batch, model.n_in)))


@torch.no_grad()
def run_torch_sequence(model: nn.Module, u: np.ndarray, dtype: str = "float32") -> np.ndarray:
    """``model.step`` over u (T, B, n_in), state fed back. Returns y (T, B, n_out)."""
    m = cpu_copy(model, dtype)
    state = m.init_state(u.shape[1], DTYPES[dtype], torch.device("cpu"))
    out = []
    for k in range(u.shape[0]):
        y, state = m.step(torch.as_tensor(u[k], dtype=DTYPES[dtype]), state)
        out.append(y.numpy())
    return np.stack(out)


def run_onnx_sequence(session, u: np.ndarray) -> np.ndarray:
    """The exported graph over u (T, B, n_in), state fed back by name. Returns y (T, B, n_out)."""
    inputs = session.get_inputs()
    dtype = np.float64 if inputs[0].type == "tensor(double)" else np.float32
    out_names = [o.name for o in session.get_outputs()]
    feed = {i.name: np.zeros((u.shape[1], i.shape[1]), dtype=dtype) for i in inputs[1:]}
    ys = []
    for k in range(u.shape[0]):
        feed[inputs[0].name] = u[k].astype(dtype)
        res = dict(zip(out_names, session.run(None, feed)))
        ys.append(res["y"])
        for name in feed:
            if name + "_next" in res:
                feed[name] = res[name + "_next"]
    return np.stack(ys)


def check_export(model: nn.Module, info: ExportInfo, steps: int = 50, batch: int = 4, seed: int = 0) -> float:
    """Max |y_exported - y_torch| over a ``steps``-long sequence, state fed back (both in info.dtype)."""
    u = _drive(model, steps, batch, seed)
    ref = run_torch_sequence(model, u, info.dtype if info.format != "numpy" else "float64")
    if info.format == "onnx":
        got = run_onnx_sequence(onnx_session(info.path), u)
    elif info.format == "torchscript":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", category=DeprecationWarning)
            mod = torch.jit.load(info.path)
        dt = DTYPES[info.dtype]
        state = cpu_copy(model, info.dtype).init_state(batch, dt, torch.device("cpu"))
        got = []
        with torch.no_grad():
            for k in range(steps):
                y, *state = mod(torch.as_tensor(u[k], dtype=dt), *state)
                got.append(y.numpy())
        got = np.stack(got)
    else:
        ns = NumpyStep.load(info.path)
        state = ns.init_state(batch)
        got = []
        for k in range(steps):
            y, state = ns.step(u[k], state)
            got.append(y)
        got = np.stack(got)
    diff = float(np.abs(got.astype(np.float64) - ref.astype(np.float64)).max())
    info.check_max_abs_diff, info.check_steps = diff, steps
    return diff


# ------------------------------------------------------------- numpy step
class NumpyStep:
    """:meth:`MNN.step` (or a StaticMLP forward) in plain numpy, float64.

    ``step(u, state) -> (y, state)`` with u (n_in,) or (B, n_in) raw, the
    state the tuple of ``MNN.step`` as numpy arrays (``init_state(batch)``;
    batch None gives 1-d arrays for a single query). The output
    de-normalisation is folded into the last layer. ``save``/``load`` use an
    ``.npz`` of the folded arrays (no torch needed to run it).
    """

    def __init__(self, arrays: dict, meta: Optional[dict] = None) -> None:
        #: the export metadata (:func:`export_metadata`), or None
        self.meta = meta
        self._arrays = {k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()}
        a = self._arrays
        self.delay = int(a["delay"])
        self.n_stages = int(a["n_stages"])
        self.in_mean, self.inv_std = a["in_mean"], a["inv_std"]
        self.n_in = self.in_mean.shape[0]
        self.memory = bool(a["memory"])
        #: an anchored MLP's mask: y = |u - u0| (net(u) - net(u0)), u0 = u * anchor_keep (None: y = net(u))
        self.anchor_keep = a.get("anchor_keep")
        self.out_memory = bool(a.get("out_memory", 0))
        self.stages = []
        for c in range(self.n_stages):
            w = a.get(f"w{c}")
            self.stages.append(
                (
                    a.get(f"m{c}"),
                    a[f"wm{c}"],
                    w if w is not None and w.size else None,
                    a[f"b{c}"],
                    c < self.n_stages - 1,
                )
            )
        # NBC(c) of every layer that carries memory (the input of each stage).
        self.sizes = [s[1].shape[0] for s in self.stages]
        #: a network with k heads: the last layer gives k answers and k gate logits (1: the answer)
        self.heads = int(a.get("heads", 1))
        self.n_out = self.stages[-1][1].shape[1] // self.heads - (self.heads > 1)
        if self.out_memory:
            self.sizes.append(self.n_out)
            self.out_m, self.out_beta = a["om"], a["ob"]
            self.out_mean, self.out_std = a["out_mean"], a["out_std"]
        # hidden activation: 0 sigmoid (the paper's, and files written before
        # the choice existed), 1 tanh, 2 silu (model.ACTIVATIONS order)
        from scipy.special import expit

        kind = ACTIVATIONS[int(a.get("activation", 0))]
        self._expit = {"sigmoid": expit, "tanh": np.tanh, "silu": lambda x: x * expit(x)}[kind]

    @classmethod
    @torch.no_grad()
    def from_model(cls, model: nn.Module) -> "NumpyStep":
        _check_model(model)
        model = cpu_copy(model, "float64")  # M = sigmoid(theta) in float64 too
        f = lambda t: t.detach().numpy()  # noqa: E731
        out_std, out_mean = f(model.out_std), f(model.out_mean)
        arrays = {"in_mean": f(model.in_mean), "inv_std": 1.0 / f(model.in_std)}
        out_memory = isinstance(model, MNN) and model.output_memory
        if isinstance(model, MNN):
            stages = [(s.memory.coefficient, s.wm, s.w, s.bias) for s in model.stages]
            arrays.update(delay=model.memory_delay, memory=1, out_memory=int(out_memory))
            if out_memory:  # V^N in normalised units feeds the output memory: no folding
                arrays.update(om=f(model.out_memory.coefficient), ob=f(model.out_feedback), out_mean=out_mean, out_std=out_std)
        else:
            stages = [(None, layer.weight, None, layer.bias) for layer in model.layers]
            arrays.update(delay=1, memory=0, activation=ACTIVATIONS.index(model.activation))
            if getattr(model, "anchor", None) is not None:  # y = |u - u0| (net(u) - net(u0)): out_mean cancels
                arrays["anchor_keep"] = f(model.anchor_keep)
            if model.heads > 1:  # k answers then k gate logits: the answers' columns de-normalised, the gate's kept
                k = model.heads
                arrays["heads"] = k
                out_std = np.concatenate([np.tile(out_std, k), np.ones(k)])
                out_mean = np.concatenate([np.tile(out_mean, k), np.zeros(k)])
        arrays["n_stages"] = len(stages)
        last = len(stages) - 1
        for c, (m, wm, w, b) in enumerate(stages):
            wmT, bb = f(wm).T.copy(), f(b)
            wT = f(w).T.copy() if w is not None else np.zeros((0, 0))
            if c == last and not out_memory:  # y = out_mean + out_std * a
                wmT, bb = wmT * out_std, bb * out_std + out_mean
                wT = wT * out_std if wT.size else wT
            arrays[f"wm{c}"], arrays[f"w{c}"], arrays[f"b{c}"] = wmT, wT, bb
            if m is not None:
                arrays[f"m{c}"] = f(m)
        return cls(arrays)

    def save(self, path: str | Path) -> None:
        extra = {} if self.meta is None else {"meta": np.array(json.dumps(self.meta))}
        atomic_write(path, lambda fh: np.savez(fh, **self._arrays, **extra))

    @classmethod
    def load(cls, path: str | Path) -> "NumpyStep":
        with np.load(path, allow_pickle=False) as f:
            meta = json.loads(str(f["meta"])) if "meta" in f.files else None
            if isinstance(meta, dict) and "seeded" in meta:
                raise ExportError(f"{path}: a seeded export (inputs x, z, seed): load it with "
                                  "mnn_torch.export.seeded.NumpySeededStep")
            return cls({k: f[k] for k in f.files if k != "meta"}, meta=meta)

    def _static(self, u: np.ndarray) -> np.ndarray:
        """The MLP's forward pass (output de-normalisation folded in)."""
        v = (u - self.in_mean) * self.inv_std
        for m, wmT, wT, b, sig in self.stages:
            a = v @ wmT + b
            v = self._expit(a) if sig else a
        if self.heads == 1:
            return v
        k, n = self.heads, self.n_out
        q, logit = v[..., :k * n].reshape(*v.shape[:-1], k, n), v[..., k * n:]
        score = np.where(np.isnan(logit), -np.inf, logit)  # as mnn_torch.nn.model.pick_head
        first = np.argmax(score >= score.max(-1, keepdims=True) - GATE_TIE, axis=-1)
        return np.take_along_axis(q, first[..., None, None], -2)[..., 0, :]

    def init_state(self, batch: Optional[int] = None) -> Tuple[np.ndarray, ...]:
        if not self.memory:
            return ()
        state = []
        for n in self.sizes:
            shape = (n,) if batch is None else (batch, n)
            state += [np.zeros(shape), np.zeros(shape)]
        return tuple(state)

    def step(self, u: np.ndarray, state: Sequence[np.ndarray] = ()) -> Tuple[np.ndarray, tuple]:
        if not self.memory:
            if self.anchor_keep is not None:
                u0 = u * self.anchor_keep
                size = np.linalg.norm(u - u0, axis=-1, keepdims=True)
                return size * (self._static(u) - self._static(u0)), ()
            return self._static(u), ()
        v = (u - self.in_mean) * self.inv_std
        new = []
        delay1 = self.delay == 1
        for c, (m, wmT, wT, b, sig) in enumerate(self.stages):
            vm_prev, v_prev = state[2 * c], state[2 * c + 1]
            src = v_prev if delay1 else v
            vm = src + m * (vm_prev - src)
            a = vm @ wmT + b
            if wT is not None:
                a = a + v @ wT
            new.append(vm)
            new.append(v)
            v = self._expit(a) if sig else a
        if self.out_memory:  # V^N = A^N + beta Vm^N, Vm^N = M Vm^N(k-1) + (1 - M) V^N(k-1)
            vm_prev, v_prev = state[-2], state[-1]
            vm = v_prev + self.out_m * (vm_prev - v_prev)
            v = v + self.out_beta * vm
            new += [vm, v]
            return self.out_mean + self.out_std * v, tuple(new)
        return v, tuple(new)
