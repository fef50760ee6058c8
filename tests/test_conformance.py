"""One conformance table: every runtime of the numerics against the torch float64 reference.

The same rows go through every runtime: the shipped Panda (configs/panda-workspace.yaml's arm,
pose task, n = 7, m = 6, r = 1), postures (the seeds) uniform inside the joint limits, a
second independent posture q0 and a far target x_far (the pose code of a third) for the
extended residual away from the seed, targets x the pose codes of postures near the seeds, z
uniform in [-0.01, 0.01], and a small random anchored
StaticMLP on the seeded coding (float64, its own normalisation, as tests/test_stream.py builds
it). The rows are rounded to float32 once, so that the float32 exports are handed exactly the
inputs every other runtime gets (their error is then the runtime's, not the input's rounding).

Quantities (:data:`REFERENCE`, each the torch float64 reference):

- ``fk``: the pose code fk(seed) (p, R[:, 0], R[:, 1]); ``jacobian``: the geometric J (m, n);
  ``null_space``: the cofactor basis N (n, 1);
- ``residual``, ``J_F``: F(seed; q0) - (x_far, z) and dF/dq there (q0 an independent posture:
  g and the terms of dg/dq that carry grad phi far from 0; x_far the pose code of an independent
  posture: orientation errors up to pi); ``residual_at_seed``, ``J_F_at_seed``: F(seed; seed) - (x, z)
  and dF/dq there (what the seeded coding evaluates);
- ``coding_u``, ``coding_base``: the seeded coding (u, base) = seeded_inputs(x, z, seed);
- ``network``: the MLP alone, y = net(u) on the reference's u;
- ``answer``: the seeded network's answer q = base + net(u);
- ``newton_step``, ``newton_step_plain``: q after one iteration of solve_extended (its default
  damped step; ``newton=True``) from the reference answer, q0 = seed.

A runtime is one :class:`Runtime` in :data:`RUNTIMES`: a name, the optional packages it needs,
an adapter ``(rows, quantity) -> array`` and its tolerance for each quantity it implements. The
error of a runtime on a quantity is max over rows of max |got - ref| / (1 + max |ref|) (the row's
largest entry sets its scale). Adding a backend is adding one entry to RUNTIMES.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
import torch

from mnn_torch.config import load_config
from mnn_torch.data.regions import uniform_postures
from mnn_torch.kinematics.arms import make_arm
from mnn_torch.runtime.network_ik import NetworkIK
from mnn_torch.nn.model import StaticMLP
from mnn_torch.nn.seeded import anchored_inputs, seeded_inputs, seeded_width
from mnn_torch.solve.newton import solve_extended

F64 = torch.float64
CONFIG = "configs/panda-workspace.yaml"
HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
DOMAIN = {"region": {"kind": "seeded", "reach_m": 0.1, "reach_deg": 20.0}, "z_range": [-0.01, 0.01]}
ROWS = 200
#: how far (rad, per joint, normal) the postures whose pose codes are the targets lie from the seeds
NEAR = 0.05


# ---------------------------------------------------------------- the rows
@dataclasses.dataclass
class Rows:
    """The inputs every runtime gets (float64 numpy, float32-representable) and what the adapters share."""

    arm: object
    model: StaticMLP
    seed: np.ndarray  # (B, n): the posture, q of fk / jacobian / null_space / residual, and the coding's seed
    q0: np.ndarray  # (B, n): an independent posture, phi's origin of ``residual`` and ``J_F``
    x: np.ndarray  # (B, x_dim): pose codes of postures near the seeds
    x_far: np.ndarray  # (B, x_dim): pose codes of independent postures, the target of ``residual``
    z: np.ndarray  # (B, r)
    tmp: Path

    def t(self, *names: str):
        return [torch.from_numpy(getattr(self, k)) for k in names]

    @functools.cached_property
    def ik(self) -> NetworkIK:
        return NetworkIK(self.model, self.arm, home=HOME, domain=DOMAIN)

    @functools.cached_property
    def coded(self) -> tuple[np.ndarray, np.ndarray]:
        """The reference's (u, base): the input ``network`` feeds every MLP, and the reference answer's."""
        u, base = seeded_inputs(self.arm, *self.t("x", "z", "seed"))
        return u.numpy(), base.numpy()

    @functools.cached_property
    def start(self) -> np.ndarray:
        """The reference answer (base + net(u)): the Newton step's start."""
        return REFERENCE["answer"](self)


def _random_mlp(arm) -> StaticMLP:
    """An untrained anchored SiLU MLP on the seeded coding with a normalisation of its own (every
    term of the forward pass matters), float64."""
    torch.manual_seed(1)
    w, k = seeded_width(arm.n), arm.n
    model = StaticMLP(w, [24, 12], k, init_range=None, activation="silu", anchor=anchored_inputs(k)).double()
    g = torch.Generator().manual_seed(2)
    model.set_normalization(torch.randn(w, generator=g, dtype=F64), 0.5 + torch.rand(w, generator=g, dtype=F64),
                            1e-2 * torch.randn(k, generator=g, dtype=F64), 0.05 + torch.rand(k, generator=g, dtype=F64))
    return model.eval()


@pytest.fixture(scope="module")
def rows(tmp_path_factory) -> Rows:
    arm = make_arm(load_config(CONFIG).arm)
    rng = np.random.default_rng(20240611)
    f32 = lambda a: np.ascontiguousarray(np.asarray(a, dtype=np.float32), dtype=np.float64)  # noqa: E731
    seed = f32(uniform_postures(arm, rng, ROWS))
    q0 = f32(uniform_postures(arm, rng, ROWS))
    lo, hi = (t.numpy() for t in arm.joint_limits())
    near = np.clip(seed + NEAR * rng.normal(size=seed.shape), lo, hi)
    x = f32(arm.fk(torch.from_numpy(near)).numpy())
    x_far = f32(arm.fk(torch.from_numpy(uniform_postures(arm, rng, ROWS))).numpy())
    z = f32(rng.uniform(-0.01, 0.01, size=(ROWS, arm.r)))
    assert ((seed >= lo) & (seed <= hi)).all()  # (the float32 rounding kept every seed inside its limits)
    return Rows(arm, _random_mlp(arm), seed, q0, x, x_far, z, tmp_path_factory.mktemp("conformance"))


# ---------------------------------------------------------------- the torch float64 reference
def _step(rows: Rows, backend: str, plain: bool) -> np.ndarray:
    """q after one iteration of solve_extended (its defaults otherwise) from the reference answer, q0 = seed."""
    x, seed, z = rows.t("x", "seed", "z")
    sol = solve_extended(rows.arm, x, torch.from_numpy(rows.start), q0=seed, z=z, max_iter=1, newton=plain,
                         backend=backend)
    return sol.q.numpy()


@torch.no_grad()
def _reference_answer(rows: Rows) -> np.ndarray:
    u, base = (torch.from_numpy(a) for a in rows.coded)
    return (base + rows.model(u)[0]).numpy()


@torch.no_grad()
def _reference_network(rows: Rows) -> np.ndarray:
    return rows.model(torch.from_numpy(rows.coded[0]))[0].numpy()


def _at_seed(rows: Rows):
    seed, x, z = rows.t("seed", "x", "z")
    return rows.arm.extended_residual_and_jacobian(seed, seed, x, z)


#: quantity -> the torch float64 reference (rows) -> (B, ...) array
REFERENCE: dict[str, Callable[[Rows], np.ndarray]] = {
    "fk": lambda rows: rows.arm.fk(*rows.t("seed")).numpy(),
    "jacobian": lambda rows: rows.arm.jacobian(*rows.t("seed")).numpy(),
    "null_space": lambda rows: rows.arm.null_space(*rows.t("seed")).numpy(),
    "residual": lambda rows: rows.arm.extended_residual(*rows.t("seed", "q0", "x_far", "z")).numpy(),
    "J_F": lambda rows: rows.arm.extended_jacobian(*rows.t("seed", "q0")).numpy(),
    "residual_at_seed": lambda rows: _at_seed(rows)[0].numpy(),
    "J_F_at_seed": lambda rows: _at_seed(rows)[1].numpy(),
    "coding_u": lambda rows: rows.coded[0],
    "coding_base": lambda rows: rows.coded[1],
    "network": _reference_network,
    "answer": _reference_answer,
    "newton_step": lambda rows: _step(rows, "torch", plain=False),
    "newton_step_plain": lambda rows: _step(rows, "torch", plain=True),
}


# ---------------------------------------------------------------- the adapters
def numba_kernel(rows: Rows, quantity: str) -> np.ndarray:
    """mnn_torch/solve/_kernel.py one row at a time on fast.chain_constants' packing: ``residual``
    (its forward pass, J and N are left in the scratch), ``jacobian`` (J_F), and
    solve_extended(backend="numba") for the step."""
    from mnn_torch.solve import _kernel as k
    from mnn_torch.solve import fast

    if quantity.startswith("newton_step"):
        return _step(rows, "numba", plain=quantity == "newton_step_plain")
    arm = rows.arm
    pose = arm.task == "pose"
    C = fast.chain_constants(arm)
    S = k._scratch(arm.n, arm.m)
    Rd, rv = np.empty((3, 3)), np.empty(arm.n)
    out = []
    for i in range(len(rows.seed)):
        q, x, z = rows.seed[i], (rows.x_far if quantity == "residual" else rows.x)[i], rows.z[i]
        if pose:
            k.rotation_from_code(x, Rd)
        assert not k.residual(q, q if quantity.endswith("_at_seed") else rows.q0[i], x, z, Rd, pose, arm.m, C, S, rv)
        if quantity.startswith("J_F"):
            assert k.jacobian(pose, arm.m, C, S)  # (J_F finite: the kernel keeps the row)
        if quantity == "fk":  # the tip position and rotation of the forward pass (the scratch's ptip, Rt)
            out.append(np.concatenate([S[2], S[3][:, 0], S[3][:, 1]]))
            continue
        out.append({"jacobian": S[7], "null_space": S[10], "J_F": S[17], "J_F_at_seed": S[17]}.get(quantity, rv).copy())
    return np.stack(out)


def numba_stream(rows: Rows, quantity: str) -> np.ndarray:
    """mnn_torch/solve/_stream_kernel.py through SeededStream (``coding``, the call without refine),
    its ``mlp`` on the reference's u, and its ``stream_row`` refinement packed with max_iter = 1."""
    from mnn_torch.solve import _stream_kernel as sk
    from mnn_torch.solve import route
    from mnn_torch.runtime.stream import SeededStream

    stream = SeededStream(rows.ik, backend="numba")
    B = len(rows.seed)
    if quantity in ("coding_u", "coding_base"):
        return np.stack([stream.coding(rows.x[i], rows.z[i], seed=rows.seed[i])[quantity == "coding_base"] for i in range(B)])
    if quantity == "answer":
        return np.stack([stream(rows.x[i], rows.z[i], seed=rows.seed[i], refine=False)[0] for i in range(B)])
    P, L = route.pack_network(rows.model, rows.arm)
    n, widest = rows.arm.n, int(L[sk.H_WIDEST])
    if quantity == "network":
        _, o = sk.chain_views(P, L, n)
        h0, h1, g0, g1 = (np.zeros(widest) for _ in range(4))
        y = np.zeros((B, n))
        for i, u in enumerate(rows.coded[0]):
            sk.mlp(P, o, L, u, h0, h1, g0, g1, y[i])
        return y
    L = L.copy()
    L[sk.H_MAX_ITER], L[sk.H_NEWTON] = 1, int(quantity == "newton_step_plain")
    F, I = sk.scratch(n, rows.arm.m, rows.arm.x_dim, widest)
    q, info = np.zeros((B, n)), np.zeros(sk.INFO_SIZE)
    for i in range(B):
        sk.stream_row(rows.x[i], rows.seed[i], rows.z[i], P, L, F, I, q[i], info, sk.REFINE)
        assert info[sk.INFO_STATUS] == sk.OK and info[sk.INFO_ITERATIONS] <= 1
    return q


def _own_jacobian(ps, zs, p, cross, cat):
    """J (B, 6, n) from a runtime's own joint origins, axes and tip position (J_v = z_i x (p - p_i), J_w = z_i)."""
    return [cat([cross(zi, p - pi), zi]) for pi, zi in zip(ps, zs)]


def torch_unrolled(rows: Rows, quantity: str) -> np.ndarray:
    """export_seeded's ONNX-safe torch modules in memory, float64: SeededCoding (its forward
    kinematics, null space, residual and J_F at the seed, coding) and SeededStepModule (the answer)."""
    from mnn_torch.export.step import cpu_copy
    from mnn_torch.export.ops import cross
    from mnn_torch.export.seeded import SeededCoding, SeededStepModule, seeded_constants

    constants = seeded_constants(rows.arm)
    seed, x, z = rows.t("seed", "x", "z")
    coding = SeededCoding(constants)
    with torch.no_grad():
        if quantity == "answer":
            return SeededStepModule(cpu_copy(rows.model, "float64"), constants).eval()(x, z, seed).numpy()
        if quantity in ("coding_u", "coding_base"):
            return coding(x, z, seed)[quantity == "coding_base"].numpy()
        if quantity.endswith("_at_seed"):
            return coding.residual_and_jacobian(x, z, seed)[quantity == "J_F_at_seed"].numpy()
        ps, zs, p, R = coding.forward_kinematics(seed)
        if quantity == "fk":
            return torch.cat([p, R[..., 0], R[..., 1]], -1).numpy()
        J = torch.stack(_own_jacobian(ps, zs, p, cross, lambda ab: torch.cat(ab, -1)), -1)
        return (J if quantity == "jacobian" else coding.null_space(J)).numpy()


def numpy_seeded(rows: Rows, quantity: str) -> np.ndarray:
    """export_seeded.NumpySeededStep in memory (numpy's determinants and solves): its forward
    kinematics, null space, residual and J_F at the seed, coding and answer."""
    from mnn_torch.export.seeded import NumpySeededStep

    ns = NumpySeededStep.from_model(rows.model, rows.arm)
    if quantity == "answer":
        return ns(rows.x, rows.z, rows.seed)
    if quantity in ("coding_u", "coding_base"):
        return ns.coding(rows.x, rows.z, rows.seed)[quantity == "coding_base"]
    if quantity.endswith("_at_seed"):
        return ns.residual_and_jacobian(rows.x, rows.z, rows.seed)[quantity == "J_F_at_seed"]
    pj, zj, p, R = ns.forward_kinematics(rows.seed)
    if quantity == "fk":
        return np.concatenate([p, R[..., 0], R[..., 1]], -1)
    J = np.stack(_own_jacobian(np.swapaxes(pj, 0, 1), np.swapaxes(zj, 0, 1), p, np.cross,
                               lambda ab: np.concatenate(ab, -1)), -1)
    return J if quantity == "jacobian" else ns.null_space(J)


def _one_then_rest(run, *arrays) -> np.ndarray:
    """``run`` on the first row alone, then on the rest (a file's batch is a dynamic axis), stacked."""
    return np.concatenate([run(*(a[:1] for a in arrays)), run(*(a[1:] for a in arrays))])


def seeded_file(fmt: str, dtype: str) -> Callable[[Rows, str], np.ndarray]:
    """The answer of a seeded file written by NetworkIK.export (export_seeded, the export's own check
    passing) and run by run_seeded_export (on a batch of one, then the rest)."""
    ext = {"onnx": ".onnx", "torchscript": ".pt", "numpy": ".npz"}[fmt]

    def adapter(rows: Rows, quantity: str) -> np.ndarray:
        from mnn_torch.export.seeded import run_seeded_export

        assert quantity == "answer"
        info = rows.ik.export(rows.tmp / f"seeded-{dtype}{ext}", fmt=fmt, dtype=dtype)
        assert (info.format, info.dtype) == (fmt, dtype)
        return _one_then_rest(lambda *a: run_seeded_export(info, *a), rows.x, rows.z, rows.seed)

    return adapter


def step_file(fmt: str, dtype: str) -> Callable[[Rows, str], np.ndarray]:
    """The MLP alone (y = net(u)) as mnn_torch.export writes the single step: StepModule in memory
    (``fmt`` "module"), NumpyStep (saved and loaded), export_onnx run by onnx_session,
    export_torchscript run by torch.jit.load (the files on a batch of one, then the rest)."""

    def adapter(rows: Rows, quantity: str) -> np.ndarray:
        import warnings

        from mnn_torch.export.step import NumpyStep, StepModule, cpu_copy, export_onnx, export_torchscript, onnx_session

        assert quantity == "network"
        u = rows.coded[0].astype(np.float32 if dtype == "float32" else np.float64)
        if fmt == "module":
            with torch.no_grad():
                return StepModule(cpu_copy(rows.model, dtype))(torch.from_numpy(u))[0].numpy()
        ext = {"numpy": ".npz", "onnx": ".onnx", "torchscript": ".pt"}[fmt]
        path = rows.tmp / f"step-{dtype}{ext}"
        if fmt == "numpy":
            NumpyStep.from_model(rows.model).save(path)
            step = NumpyStep.load(path)
            return _one_then_rest(lambda v: step.step(v)[0], u)
        if fmt == "onnx":
            export_onnx(rows.model, path, dtype=dtype)
            session = onnx_session(path)
            return _one_then_rest(lambda v: session.run(["y"], {"u": v})[0], u).astype(np.float64)
        export_torchscript(rows.model, path, dtype=dtype)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # (torch >= 2.9 deprecates torch.jit)
            mod = torch.jit.load(str(path))

        @torch.no_grad()
        def run(v):
            y = mod(torch.from_numpy(v))
            return (y[0] if isinstance(y, (tuple, list)) else y).numpy()

        return _one_then_rest(run, u).astype(np.float64)

    return adapter


# ---------------------------------------------------------------- the table
@dataclasses.dataclass(frozen=True)
class Runtime:
    """One runtime: ``adapter(rows, quantity)`` gives its (B, ...) array for each quantity in ``tol``,
    held to the torch float64 reference within that tolerance; ``needs``: optional packages (skipped
    where missing)."""

    name: str
    adapter: Callable[[Rows, str], np.ndarray]
    tol: dict
    needs: tuple = ()


#: Tolerances (on the error of :func:`_error`). float64 runtimes: the same formulas in another
#: order of operations (the exports' coding with a QR and a Cholesky in place of LU, the kernels
#: row by row): rounding, amplified where J_F is ill-conditioned. Measured on these rows, also with
#: MKL_CBWR=COMPATIBLE and ATEN_CPU_CAPABILITY=default: 1e-16 (kinematics, residuals, J_F, the MLP),
#: 1.5e-14 (coding, answer), 4e-15 (plain Newton step) and 1.8e-12 (the damped step: J_F^T J_F
#: squares J_F's condition number; the stream starts from its own answer, 1e-14 from the reference's).
KINEMATICS = dict(fk=1e-14, jacobian=1e-14, null_space=1e-14)
AT_SEED = dict(residual_at_seed=1e-14, J_F_at_seed=1e-14)
CODING = dict(coding_u=2e-13, coding_base=2e-13)
#: float32 exports: the MLP in float32, q rounded to float32 (measured 4e-8). An export is held to
#: 1e-4 by its own check (NetworkIK.export); this one so that |q - the float32 torch path| <= 1e-5
#: follows.
F32 = 2e-6

RUNTIMES = [
    Runtime("numba-kernel", numba_kernel,
            dict(KINEMATICS, **AT_SEED, residual=1e-14, J_F=1e-14, newton_step=1e-11, newton_step_plain=1e-12),
            needs=("numba",)),
    Runtime("numba-stream", numba_stream,
            dict(CODING, network=1e-14, answer=2e-13, newton_step=1e-11, newton_step_plain=1e-12), needs=("numba",)),
    Runtime("torch-unrolled", torch_unrolled, dict(KINEMATICS, **AT_SEED, **CODING, answer=2e-13)),
    Runtime("numpy-seeded", numpy_seeded, dict(KINEMATICS, **AT_SEED, **CODING, answer=2e-13)),
    Runtime("onnx-seeded-f64", seeded_file("onnx", "float64"), dict(answer=2e-13), needs=("onnx", "onnxruntime")),
    Runtime("onnx-seeded-f32", seeded_file("onnx", "float32"), dict(answer=F32), needs=("onnx", "onnxruntime")),
    Runtime("torchscript-seeded-f64", seeded_file("torchscript", "float64"), dict(answer=2e-13)),
    Runtime("torchscript-seeded-f32", seeded_file("torchscript", "float32"), dict(answer=F32)),
    Runtime("npz-seeded", seeded_file("numpy", "float64"), dict(answer=2e-13)),
    Runtime("step-module-f64", step_file("module", "float64"), dict(network=1e-14)),
    Runtime("numpy-step", step_file("numpy", "float64"), dict(network=1e-14)),
    Runtime("onnx-step-f64", step_file("onnx", "float64"), dict(network=1e-14), needs=("onnx", "onnxruntime")),
    Runtime("onnx-step-f32", step_file("onnx", "float32"), dict(network=F32), needs=("onnx", "onnxruntime")),
    Runtime("torchscript-step-f64", step_file("torchscript", "float64"), dict(network=1e-14)),
    Runtime("torchscript-step-f32", step_file("torchscript", "float32"), dict(network=F32)),
]

PAIRS = [(q, rt) for q in REFERENCE for rt in RUNTIMES if q in rt.tol]


def _error(got: np.ndarray, ref: np.ndarray) -> float:
    """max over rows of max |got - ref| / (1 + max |ref|)."""
    B = len(ref)
    got, ref = np.asarray(got, dtype=np.float64).reshape(B, -1), ref.reshape(B, -1)
    return float((np.abs(got - ref).max(1) / (1.0 + np.abs(ref).max(1))).max())


@pytest.fixture(scope="module")
def reference(rows):
    return functools.lru_cache(maxsize=None)(lambda quantity: REFERENCE[quantity](rows))


@pytest.mark.parametrize("quantity, runtime", PAIRS, ids=[f"{q}-{rt.name}" for q, rt in PAIRS])
def test_the_runtime_computes_the_quantity_as_the_torch_float64_reference(rows, reference, quantity, runtime):
    for package in runtime.needs:
        pytest.importorskip(package)
    ref = reference(quantity)
    got = runtime.adapter(rows, quantity)
    assert np.shape(got) == ref.shape, (np.shape(got), ref.shape)
    assert np.isfinite(got).all()
    err = _error(got, ref)
    assert err <= runtime.tol[quantity], f"{runtime.name} {quantity}: {err:.3g} > {runtime.tol[quantity]:g}"


def test_the_table_names_known_quantities_and_every_quantity_has_another_runtime():
    names = [rt.name for rt in RUNTIMES]
    assert len(set(names)) == len(names)
    for rt in RUNTIMES:
        assert set(rt.tol) <= set(REFERENCE), rt.name
    for q in REFERENCE:
        assert any(q in rt.tol for rt in RUNTIMES), q


def test_the_rows_exercise_every_term_of_the_reference(rows, reference):
    # g and the terms of dg/dq that carry grad phi are far from 0 (q0 independent of the seed), the network's part
    # of the answer is not negligible (so ``answer`` tests the MLP, not only the coding), and the step
    # moves most rows (so ``newton_step`` tests a step, not a rejection)
    m = rows.arm.m
    assert np.abs(reference("residual")[:, m:]).max() > 0.1
    # the far targets put the orientation error in so3_log's near-pi regime (angle > 2.1 rad) too
    angle = np.linalg.norm(reference("residual")[:, 3:6], axis=1)
    assert (angle > 2.1).sum() > 10 and (angle < 2.0).sum() > 10
    assert np.abs(reference("J_F")[:, m:] - reference("J_F_at_seed")[:, m:]).max() > 0.1  # the grad phi terms
    assert np.abs(reference("answer") - reference("coding_base")).max() > 1e-3
    for q in ("newton_step", "newton_step_plain"):
        moved = np.abs(reference(q) - np.clip(rows.start, *(t.numpy() for t in rows.arm.joint_limits()))).max(1) > 1e-6
        assert moved.mean() > 0.5, q
