"""The Memory Neural Network (MNN) and its static-MLP ablation baseline.

Paper section 3 ("Generalized MNN equations" and "Double back-propagation";
docs/paper.md section 2). Layers c = 0 (input), 1..NBCC (hidden, sigmoid) and
N = NBCC + 1 (linear output). The input layer and every hidden layer carry
memory neurons (:class:`mnn_torch.nn.memory.MemoryNeurons`):

    V^0(k)  = u(k)                                           (normalised input)
    Vm^c(k) = M^c Vm^c(k-1) + (I - M^c) V^c(k-d)             c = 0..NBCC
    A^c(k)  = Wm^(c-1) Vm^(c-1)(k) + W^(c-1) V^(c-1)(k) + B^c   c = 1..N
    V^c(k)  = sigmoid(A^c(k))  (c <= NBCC),   V^N(k) = A^N(k)

The paper's prose says the memory neurons sit on the "hidden layer and output
layer", but its equations and Lagrangian put them on the input and hidden
layers (the output layer is linear and memoryless); we follow the equations by
default. ``output_memory=True`` adds the prose's reading in the form of
Sastry et al. (1994): each output neuron gets a memory neuron fed back into it
with a learnable coefficient beta (parameters ``out_memory.theta``, M^N =
sigmoid(theta), and ``out_feedback``, beta):

    V^N(k)  = A^N(k) + beta Vm^N(k),   Vm^N(k) = M^N Vm^N(k-1) + (I - M^N) V^N(k-1)

always with the unit delay. The recurrence stays linear (Vm^N(k) =
(M^N + (I - M^N) beta) Vm^N(k-1) + (I - M^N) A^N(k-1)), so the parallel scan
and the adjoint cover it.

d = 1 is the paper's equation; d = 0 lets the memory see V^c(k) as well.
W^0 = 0 in the paper ("to avoid direct relation between input and output");
here it is simply not created unless ``direct_input=True``.

Parameter names follow the paper's indices: ``stages[c]`` is everything that
maps layer c to layer c + 1, i.e. ``stages.{c}.memory.theta`` (M^c through
M = sigmoid(theta)), ``stages.{c}.wm`` (Wm^c), ``stages.{c}.w`` (W^c) and
``stages.{c}.bias`` (B^(c+1)). Weights are ``(NBC(c+1), NBC(c))`` as in
``nn.Linear``.

The network sees normalised data; the normalisation is stored with the model
(buffers ``in_mean``, ``in_std``, ``out_mean``, ``out_std``; the base class
:class:`mnn_torch.nn.base.Normalized`) and ``forward`` takes and returns raw units.
The training loss is in :mod:`mnn_torch.nn.loss`, the paper's adjoint gradient
("double back-propagation") in :mod:`mnn_torch.nn.adjoint`.
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence, Tuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mnn_torch.nn.base import Normalized, State, check_sizes, uniform_
from mnn_torch.nn.memory import MemoryNeurons, memory_loop, memory_scan

__all__ = ["ACTIVATIONS", "DTYPES", "GATE_TIE", "MNN", "MODEL_KINDS", "StaticMLP", "model_from_spec", "model_for_config",
           "pick_head"]

#: The training/inference dtypes by their config names.
DTYPES = {"float32": torch.float32, "float64": torch.float64}

#: Hidden-layer activations of the static MLP (config ``model.activation``):
#: the paper's sigmoid, and tanh and SiLU (x sigmoid(x)) for the larger nets
#: of the URDF presets. The MNN keeps the paper's sigmoid.
_ACT = {"sigmoid": torch.sigmoid, "tanh": torch.tanh, "silu": F.silu}
ACTIVATIONS = tuple(_ACT)


class _Stage(nn.Module):
    """The connections from layer c to layer c + 1: M^c, Wm^c, W^c (optional), B^(c+1)."""

    def __init__(self, n_from: int, n_to: int, direct: bool, delay: int, parallel: bool) -> None:
        super().__init__()
        self.memory = MemoryNeurons(n_from, delay=delay, parallel=parallel)
        self.wm = nn.Parameter(torch.empty(n_to, n_from))
        if direct:
            self.w = nn.Parameter(torch.empty(n_to, n_from))
        else:
            self.register_parameter("w", None)
        self.bias = nn.Parameter(torch.empty(n_to))


class MNN(Normalized):
    """Memory Neural Network (paper section 3), batch-first.

    Args:
        n_in: NBC(0), number of inputs.
        hidden: NBC(1..NBCC), hidden layer sizes (sigmoid neurons).
        n_out: NBC(N), number of (linear) outputs.
        memory_delay: d in {1, 0}; 1 is the paper's Vm(k) = M Vm(k-1) + (I - M) V(k-1).
        direct_input: create W^0 (the paper fixes W^0 = 0: the first hidden
            layer then sees the input only through its memory neurons).
        parallel: evaluate the memory recurrence with the doubling scan (True)
            or the reference step loop (False).
        init_range: weights and biases start U[-init_range, init_range]
            (paper: [-1, 1]); memory coefficients as in ``MemoryNeurons``.
        output_memory: a memory neuron on each output neuron too, fed back
            into it (the paper's prose; Sastry et al. 1994), see the module
            docstring. Off by default: the paper's equations have none.

    The state is a flat tuple ``(Vm^0, V^0, Vm^1, V^1, ..., Vm^NBCC, V^NBCC)``
    of the last time step, each (B, NBC(c)), in normalised units, followed by
    ``(Vm^N, V^N)`` with ``output_memory``.

    Where each computation lives: the layer map A -> V of eq. "hidden" and
    "output" is :meth:`_layer` (the one definition); the memory neurons are
    :class:`~mnn_torch.nn.memory.MemoryNeurons` (scan, loop, step, first step)
    and, at the output, :meth:`_output_memory` (sequence) / :meth:`step`.
    :meth:`forward` (sequences), :meth:`step` (one time step) and
    :meth:`static` (the two static maps) only choose how the memory neurons
    are evaluated.
    """

    kind = "mnn"

    def __init__(
        self,
        n_in: int,
        hidden: Sequence[int],
        n_out: int,
        memory_delay: int = 1,
        direct_input: bool = False,
        parallel: bool = True,
        init_range: float = 1.0,
        output_memory: bool = False,
    ) -> None:
        sizes = check_sizes(n_in, list(hidden), n_out)
        if memory_delay not in (0, 1):
            raise ValueError(f"memory_delay must be 0 or 1, got {memory_delay!r}")
        if not init_range > 0:
            raise ValueError(f"init_range must be > 0, got {init_range!r}")
        if not isinstance(output_memory, bool):
            raise ValueError(f"output_memory must be true or false, got {output_memory!r}")
        super().__init__(n_in, n_out)
        self.n_in, self.hidden, self.n_out = sizes[0], sizes[1:-1], sizes[-1]
        self.heads = 1  # one answer per input (several heads are the static MLP's)
        self.memory_delay = int(memory_delay)
        self.direct_input = bool(direct_input)
        self.parallel = bool(parallel)
        self.init_range = float(init_range)
        self.output_memory = output_memory
        self.sizes = sizes
        self.stages = nn.ModuleList(
            _Stage(sizes[c], sizes[c + 1], c > 0 or self.direct_input, self.memory_delay, parallel)
            for c in range(len(sizes) - 1)
        )
        if output_memory:
            # Vm^N(k) = M^N Vm^N(k-1) + (I - M^N) V^N(k-1): always the unit
            # delay (d = 0 would feed V^N(k) into itself, an algebraic loop).
            with torch.random.fork_rng(devices=[]):  # drawn below, after the stages
                self.out_memory = MemoryNeurons(n_out, delay=1, parallel=parallel)
            self.out_feedback = nn.Parameter(torch.empty(n_out))
        else:
            self.out_memory = None
            self.register_parameter("out_feedback", None)
        self.reset_parameters()

    @torch.no_grad()
    def reset_parameters(self, generator: Optional[torch.Generator] = None) -> None:
        """Re-draw all parameters (global RNG or ``generator``), layer by layer."""
        for stage in self.stages:
            stage.memory.reset_parameters(generator)
            for param in (stage.wm, stage.w, stage.bias):
                if param is not None:
                    uniform_(param, self.init_range, generator)
        if self.out_memory is not None:  # after the stages: the other draws do not move
            self.out_memory.reset_parameters(generator)
            uniform_(self.out_feedback, self.init_range, generator)

    def init_state(
        self,
        batch: int,
        dtype: Optional[torch.dtype] = None,
        device: Optional[torch.device] = None,
    ) -> State:
        """The zero state: ``2 * (NBCC + 1)`` tensors (+ 2 with output memory), (batch, NBC(c)) each."""
        dtype = dtype or self.in_mean.dtype
        device = device or self.in_mean.device
        state: List[Tensor] = []
        for stage in self.stages:
            state.extend(stage.memory.init_state(batch, dtype, device))
        if self.out_memory is not None:
            state.extend(self.out_memory.init_state(batch, dtype, device))
        return tuple(state)

    def _layer(self, c: int, vm: Tensor, v: Tensor) -> Tensor:
        """Layer c + 1 from layer c (the one definition of the layer map):

            A^(c+1) = Wm^c Vm^c + W^c V^c + B^(c+1),   V^(c+1) = sigmoid(A^(c+1)),

        linear (V^N = A^N) at the output. vm, v: (..., NBC(c)) -> (..., NBC(c+1)).
        """
        stage = self.stages[c]
        a = F.linear(vm, stage.wm, stage.bias)
        if stage.w is not None:
            a = a + F.linear(v, stage.w)
        return torch.sigmoid(a) if c < len(self.stages) - 1 else a

    @property
    def output_coefficient(self) -> Tensor:
        """(n_out,) ``M^N + (1 - M^N) beta``: the output memory's own recurrence coefficient."""
        m = self.out_memory.coefficient
        return m + (1.0 - m) * self.out_feedback

    def _output_memory(self, a: Tensor, state: Tuple[Tensor, Tensor]) -> Tuple[Tensor, Tensor]:
        """Output memory over a sequence (Sastry et al. 1994): for A^N (B, T, n_out),

            V^N(k) = A^N(k) + beta Vm^N(k),   Vm^N(k) = M Vm^N(k-1) + (I - M) V^N(k-1),

        which is linear in Vm^N: Vm^N(k) = (M + (I - M) beta) Vm^N(k-1) + (I - M) A^N(k-1),
        one more first-order recurrence for the scan (A^N(-1) = V^N(-1) - beta Vm^N(-1)).
        Returns ``(V^N, Vm^N)``, each (B, T, n_out).
        """
        vm_last, v_last = state
        m = self.out_memory.coefficient
        a_prev = torch.cat([(v_last - self.out_feedback * vm_last).unsqueeze(1), a[:, :-1]], dim=1)
        b = (1.0 - m) * a_prev
        coef = self.output_coefficient
        vm = memory_scan(coef, b, vm_last) if self.parallel else memory_loop(coef, b, vm_last)
        return a + self.out_feedback * vm, vm

    def _run(self, x: Tensor, state: State) -> Tuple[List[Tensor], List[Tensor], State]:
        """All layer activities for a normalised input sequence.

        Args:
            x: (B, T, n_in) normalised input V^0.
            state: as returned by ``init_state``.

        Returns:
            ``(v, vm, new_state)``: v[c] = V^c for c = 0..N and vm[c] = Vm^c
            for c = 0..NBCC (and vm[N] = Vm^N with output memory), each (B, T, NBC(c)).
        """
        n_state = 2 * len(self.stages) + (2 if self.out_memory is not None else 0)
        if len(state) != n_state:
            raise ValueError(f"state must hold {n_state} tensors, got {len(state)}")
        v, vs, vms, new_state = x, [x], [], []
        for c, stage in enumerate(self.stages):
            vm, layer_state = stage.memory(v, (state[2 * c], state[2 * c + 1]))
            v = self._layer(c, vm, v)
            vs.append(v)
            vms.append(vm)
            new_state.extend(layer_state)
        if self.out_memory is not None and x.shape[1] > 0:
            v, vm = self._output_memory(v, state[-2:])
            vs[-1] = v
            vms.append(vm)
            new_state.extend((vm[:, -1], v[:, -1]))
        elif self.out_memory is not None:
            vms.append(v)
            new_state.extend(state[-2:])
        return vs, vms, tuple(new_state)

    def forward(self, u: Tensor, state: Optional[State] = None) -> Tuple[Tensor, State]:
        """Run a batch of sequences.

        Args:
            u: (B, T, n_in) raw inputs.
            state: state after the previous chunk of the same sequences;
                zeros (``init_state``) when None.

        Returns:
            ``(y, state)``: y (B, T, n_out) raw outputs and the state after the
            last step, so that running a sequence in chunks equals running it whole.
        """
        if u.dim() != 3:
            raise ValueError(f"u must be (B, T, n_in), got shape {tuple(u.shape)}")
        if state is None:
            state = self.init_state(u.shape[0], u.dtype, u.device)
        vs, _, state = self._run(self._normalize(u), state)
        return self._denormalize(vs[-1]), state

    def step(self, u_k: Tensor, state: State) -> Tuple[Tensor, State]:
        """One time step (the streaming call of a control loop).

        Args:
            u_k: (B, n_in) raw input at time k.
            state: state after time k-1 (``init_state`` at the start).

        Returns:
            ``(y_k, state)``: y_k (B, n_out) raw output and the state after time k.
        """
        v = self._normalize(u_k)
        new_state: List[Tensor] = []
        for c, stage in enumerate(self.stages):
            vm, layer_state = stage.memory.step(v, (state[2 * c], state[2 * c + 1]))
            new_state.extend(layer_state)
            v = self._layer(c, vm, v)
        if self.out_memory is not None:
            vm, _ = self.out_memory.step(v, (state[-2], state[-1]))  # d = 1: uses V^N(k-1) only
            v = v + self.out_feedback * vm
            new_state.extend((vm, v))
        return self._denormalize(v), tuple(new_state)

    def static(self, u: Tensor, mode: str) -> Tensor:
        """The network as a static map of independent inputs u (..., n_in) -> (..., n_out), raw units.

        ``"first_step"``: one step from the zero state (the memories hold
        :meth:`MemoryNeurons.first_step`; equal to ``forward`` on sequences of
        length 1). ``"steady"``: the fixed point for a held input, where every
        memory equals its layer's output (Vm^c = V^c), so that
        V^(c+1) = layer(V^c, V^c); with output memory V^N = A^N / (1 - beta).
        """
        if mode not in ("first_step", "steady"):
            raise ValueError(f"static mode must be 'first_step' or 'steady', got {mode!r}")
        v = self._normalize(u)
        for c, stage in enumerate(self.stages):
            vm = v if mode == "steady" else stage.memory.first_step(v)
            v = self._layer(c, vm, v)
        if self.out_memory is not None and mode == "steady":
            v = v / (1.0 - self.out_feedback)  # first step: Vm^N(0) = 0, V^N(0) = A^N(0)
        return self._denormalize(v)

    def config(self) -> Dict[str, Any]:
        """JSON-able constructor arguments (plus ``kind``) for :meth:`from_config` / :func:`model_from_spec`."""
        return {
            "kind": self.kind,
            "n_in": self.n_in,
            "hidden": list(self.hidden),
            "n_out": self.n_out,
            "memory_delay": self.memory_delay,
            "direct_input": self.direct_input,
            "parallel": self.parallel,
            "init_range": self.init_range,
            "output_memory": self.output_memory,
        }


class StaticMLP(Normalized):
    """Static multilayer perceptron: the MNN without memory neurons (ablation baseline).

    ``V^(c+1) = f(W^c V^c + B^(c+1))`` for hidden layers (f = ``activation``,
    the paper's sigmoid by default), linear output;
    the output at time k depends on u(k) only. Same interface as :class:`MNN`
    (the state is an empty tuple); ``forward`` accepts any ``(..., n_in)``.
    Parameters: ``layers.{c}.weight`` (W^c) and ``layers.{c}.bias`` (B^(c+1)).

    ``heads`` k > 1: the output layer gives k answers and k gate logits
    (:meth:`candidates`); ``forward`` answers with the head the gate rates best
    (:func:`pick_head`). Trained by :func:`heads_loss` (winner-takes-all), each
    head learns one branch of a map that jumps between branches, such as the
    best stationary point of a criterion other than the displacement, where one
    head would average across the jumps (docs/criteria.md).
    """

    kind = "mlp"

    def __init__(self, n_in: int, hidden: Sequence[int], n_out: int, init_range: Optional[float] = 1.0,
                 activation: str = "sigmoid", anchor: Optional[Sequence[int]] = None, heads: int = 1) -> None:
        sizes = check_sizes(n_in, list(hidden), n_out)
        if isinstance(heads, bool) or not isinstance(heads, int) or heads < 1:
            raise ValueError(f"heads must be a positive int, got {heads!r}")
        if heads > 1 and anchor is not None:
            raise ValueError("a network with several heads takes no anchor (seeded networks have one head)")
        if init_range is not None and not init_range > 0:
            raise ValueError(f"init_range must be > 0 or None, got {init_range!r}")
        if activation not in _ACT:
            raise ValueError(f"activation must be one of {ACTIVATIONS}, got {activation!r}")
        super().__init__(n_in, n_out)
        self.n_in, self.hidden, self.n_out = sizes[0], sizes[1:-1], sizes[-1]
        self.heads = heads
        self.init_range = None if init_range is None else float(init_range)
        self.activation = activation
        self._act = _ACT[activation]
        # k heads: k answers (k n outputs) and k gate logits, one layer; one head: the n answers
        self.sizes = sizes = sizes[:-1] + [heads * (sizes[-1] + 1) if heads > 1 else sizes[-1]]
        self.layers = nn.ModuleList(nn.Linear(sizes[c], sizes[c + 1]) for c in range(len(sizes) - 1))
        self.anchor = None if anchor is None else tuple(int(i) for i in anchor)
        if self.anchor is not None:
            if not self.anchor or len(set(self.anchor)) != len(self.anchor) or not all(0 <= i < sizes[0] for i in self.anchor):
                raise ValueError(f"anchor must list distinct input indices in [0, {sizes[0]}), got {list(anchor)}")
            keep = torch.ones(sizes[0])
            keep[list(self.anchor)] = 0.0
            # the anchor input u0 = u * keep: the anchored inputs zeroed (raw units)
            self.register_buffer("anchor_keep", keep, persistent=False)
        self.reset_parameters()

    @torch.no_grad()
    def reset_parameters(self, generator: Optional[torch.Generator] = None) -> None:
        """Re-draw all weights and biases U[-init_range, init_range]; with
        ``init_range`` None, U[-1/sqrt(fan_in), 1/sqrt(fan_in)] per layer (the
        scale that keeps wide layers out of saturation; torch's nn.Linear bias
        bound, used for the weights too)."""
        for layer in self.layers:
            bound = self.init_range if self.init_range is not None else layer.in_features ** -0.5
            uniform_(layer.weight, bound, generator)
            uniform_(layer.bias, bound, generator)

    def init_state(
        self,
        batch: int = 1,
        dtype: Optional[torch.dtype] = None,
        device: Optional[torch.device] = None,
    ) -> State:
        """The (empty) state of a static map."""
        return ()

    def _run(self, x: Tensor) -> List[Tensor]:
        """Layer activities V^0..V^N for a normalised input x (..., n_in)."""
        vs = [x]
        last = len(self.layers) - 1
        for c, layer in enumerate(self.layers):
            a = layer(vs[-1])
            vs.append(self._act(a) if c < last else a)
        return vs

    def forward(self, u: Tensor, state: Optional[State] = None) -> Tuple[Tensor, State]:
        """u (..., n_in) raw inputs -> ``(y, ())`` with y (..., n_out) raw outputs.

        Anchored (``anchor``: input indices): y = |u_a| out_std (net(u) - net(u0)), u0 = u with
        those inputs u_a set to 0 and |u_a| their Euclidean norm, so y vanishes to second order
        as they go to 0 (the seeded network: u_a is the step from the seed, the answer is the
        seed itself for the seed's own pose and the first-order step near it, what the network
        adds is the curvature, second order in the step)."""
        if self.heads > 1:
            q, logit = self.candidates(u)
            return pick_head(q, logit), ()
        if self.anchor is None:
            return self._denormalize(self._run(self._normalize(u))[-1]), ()
        u0 = u * self.anchor_keep
        size = torch.linalg.vector_norm(u - u0, dim=-1, keepdim=True)
        both = self._run(self._normalize(torch.stack([u, u0])))[-1]
        return size * self.out_std * (both[0] - both[1]), ()

    def candidates(self, u: Tensor) -> Tuple[Tensor, Tensor]:
        """A network with k = ``heads`` heads: u (..., n_in) raw -> (every head's answer (..., k, n_out)
        raw, the gate's logits (..., k)); ``forward`` answers with the head :func:`pick_head` takes."""
        o = self._run(self._normalize(u))[-1]
        k, n = self.heads, self.n_out
        return self._denormalize(o[..., :k * n].reshape(*o.shape[:-1], k, n)), o[..., k * n:]

    def step(self, u_k: Tensor, state: State = ()) -> Tuple[Tensor, State]:
        """u_k (B, n_in) -> ``(y_k, ())`` with y_k (B, n_out)."""
        return self.forward(u_k)

    def static(self, u: Tensor, mode: str = "first_step") -> Tensor:
        """A static map has one reading: the plain forward pass, u (..., n_in) -> (..., n_out)."""
        if mode not in ("first_step", "steady"):
            raise ValueError(f"static mode must be 'first_step' or 'steady', got {mode!r}")
        return self.forward(u)[0]

    def config(self) -> Dict[str, Any]:
        """JSON-able constructor arguments (plus ``kind``)."""
        out = {
            "kind": self.kind,
            "n_in": self.n_in,
            "hidden": list(self.hidden),
            "n_out": self.n_out,
            "init_range": self.init_range,
            "activation": self.activation,
        }
        if self.anchor is not None:
            out["anchor"] = list(self.anchor)
        if self.heads > 1:
            out["heads"] = self.heads
        return out


_KINDS = {MNN.kind: MNN, StaticMLP.kind: StaticMLP}
#: The model kinds :func:`model_from_spec` builds (config ``model.kind``).
MODEL_KINDS = tuple(_KINDS)

#: Gate logits within this of the largest count as tied: :func:`pick_head` then takes the
#: lowest such head, so a pick does not flip with a CPU's last bits at an exact tie.
GATE_TIE = 1e-6


def pick_head(q: Tensor, logit: Tensor) -> Tensor:
    """The answer (..., n) of the head the gate rates best: q (..., k, n), logit (..., k). Ties
    (within :data:`GATE_TIE`) go to the lowest index; a non-finite logit never wins over a finite one."""
    score = torch.where(torch.isnan(logit), torch.full_like(logit, -torch.inf), logit)
    best = score.amax(-1, keepdim=True)
    first = (score >= best - GATE_TIE).to(score.dtype).argmax(-1)  # argmax returns the first maximum
    return q.gather(-2, first[..., None, None].expand(*q.shape[:-2], 1, q.shape[-1])).squeeze(-2)


def model_from_spec(kind: str, **kwargs: Any) -> nn.Module:
    """A network from its own spec, as a checkpoint stores it: ``model_from_spec(**model.config())``,
    or by hand ``model_from_spec("mnn", n_in=3, hidden=[15], n_out=3)``."""
    if kind not in _KINDS:
        raise ValueError(f"unknown model kind {kind!r}; choose one of {sorted(_KINDS)}")
    return _KINDS[kind](**kwargs)


def model_for_config(cfg: Any, n_in: int, n_out: Optional[int] = None) -> nn.Module:
    """A new network for a training config: that of ``cfg.model`` (a :class:`mnn_torch.config.Config`):
    inputs (x, z), outputs q. n_in = x_dim + r (planar and position: n; pose:
    n + 3), n_out = n (default ``n_in``, the planar and position case)."""
    m = cfg.model
    n_out = n_in if n_out is None else n_out
    if m.kind == "mnn":
        return model_from_spec(
            "mnn",
            n_in=n_in,
            hidden=list(m.hidden),
            n_out=n_out,
            memory_delay=m.memory_delay,
            direct_input=m.direct_input,
            init_range=m.init_range,
            output_memory=m.output_memory,
        )
    from .coding import coding_for

    anchor = coding_for(cfg).anchored(n_out)
    return model_from_spec("mlp", n_in=n_in, hidden=list(m.hidden), n_out=n_out, init_range=m.init_range,
                           activation=m.activation, anchor=anchor, heads=m.heads)
