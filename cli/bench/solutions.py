"""Every solution of a target: ``NetworkIK.solve(..., solutions=K)`` beside a reference made of
damped Newton from many random starts per target (the workspace section's ``solutions``)."""

from __future__ import annotations

import time

import numpy as np
import torch

from mnn_torch.solve.newton import solve_extended

from .common import ratio

#: ``solve(..., solutions=K)``'s K in the workspace section, and the random starts of its reference.
SOLUTIONS_K = 8
SOLUTIONS_REFERENCE_STARTS = 512


def reference_solutions(arm, x: np.ndarray, seeds: np.ndarray, starts: int, seed: int = 0) -> list:
    """The distinct minima of phi(.; seed) among the solutions of F(q; seed) = (x, 0) that damped Newton
    reaches from ``starts`` postures uniform inside the limits per target (the pose, phi measured
    from the start, then F from it; inside the limits to 1e-10), those within
    :data:`~mnn_torch.runtime.seeded.SOLUTION_TOL` of one another counted once, classified by
    :func:`~mnn_torch.solve.pose.optimum_kind`. Returns, per target, an (M, n) array in order of phi."""
    from mnn_torch.data.regions import uniform_postures
    from mnn_torch.runtime.seeded import SOLUTION_TOL
    from mnn_torch.solve.pose import optimum_kind

    rng = np.random.default_rng(seed)
    out = []
    for i in range(len(x)):
        start = torch.as_tensor(uniform_postures(arm, rng, starts))
        xs = torch.as_tensor(x[i]).expand(starts, -1)
        sd = torch.as_tensor(seeds[i]).expand(starts, -1)
        pose = solve_extended(arm, xs, start, q0=start, tol=1e-10, stall_patience=8)
        fin = solve_extended(arm, xs, pose.q, q0=sd, tol=1e-10, stall_patience=8)
        q = fin.q[pose.converged & fin.converged]
        kept = []
        for row in q:
            if all(float((row - k).abs().max()) > SOLUTION_TOL for k in kept):
                kept.append(row)
        if not kept:
            out.append(np.zeros((0, arm.n)))
            continue
        Q = torch.stack(kept)
        kind = optimum_kind(arm, Q, sd[:len(Q)], xs[:len(Q)])
        Q = Q[kind == 1]
        out.append(Q[torch.argsort(arm.criterion(Q, sd[:len(Q)]), stable=True)].numpy())
    return out


def bench_solutions(ik, x: np.ndarray, seeds: np.ndarray, k: int = SOLUTIONS_K,
                    reference_starts: int = SOLUTIONS_REFERENCE_STARTS) -> tuple[dict, dict]:
    """``ik.solve(x, seed=seeds, refine=True, solutions=k)`` beside :func:`reference_solutions` on the
    same targets: the minima found per target, and the share of the reference's k lowest minima
    ours holds (within 1e-6 rad). Returns (figures, arrays)."""
    ik.solve(x[:2], seed=seeds[:2], refine=True, solutions=k)  # warm-up (the compiled call)
    t0 = time.perf_counter()
    res = ik.solve(x, seed=seeds, refine=True, solutions=k)
    ours_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    ref = reference_solutions(ik.arm, x, seeds, reference_starts)
    ref_s = time.perf_counter() - t0
    sol = res.solutions
    count, kinds = sol.count.numpy(), sol.optimum.numpy()
    minima = [sol.q[i, :count[i]].numpy()[kinds[i, :count[i]] == 1] for i in range(len(x))]
    wanted = found = extra = 0
    for mine, theirs in zip(minima, ref):
        top = theirs[:k]
        wanted += len(top)
        found += sum(1 for r in top if len(mine) and np.abs(mine - r).max(-1).min() <= 1e-6)
        extra += sum(1 for q in mine if not len(theirs) or np.abs(theirs - q).max(-1).min() > 1e-6)
    return {
        "targets": int(len(x)), "k": k, "reference_starts": reference_starts,
        "ours_s": ours_s, "reference_s": ref_s, "time_ratio": ratio(ours_s, ref_s),
        "ours_solutions_mean": float(count.mean()), "ours_minima_mean": float(np.mean([len(m) for m in minima])),
        "reference_minima_mean": float(np.mean([len(r) for r in ref])),
        "reference_top_k": wanted, "found_of_reference_top_k": found, "recall": ratio(found, wanted),
        "ours_minima_not_in_reference": extra,
    }, {"solutions/ours": sol.q.numpy(), "solutions/count": count}
