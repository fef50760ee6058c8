"""The networks (paper section 3): memory neurons and the MNN, and the static MLP baseline.

    memory.py   the memory-neuron recurrence (scan, loop, one step)
    base.py     what both networks share: the normalisation, the size check, the uniform init
    model.py    MNN / StaticMLP, model_from_spec / model_for_config
    loss.py     the training criteria: sse_loss, robust_terms, heads_loss
    adjoint.py  the paper's adjoint gradients (double back-propagation)
    coding.py   the input codings (plain, seeded): what a network is given and how its answer is read
    seeded.py   the seeded coding's formula (the damped step from the seed)
"""

from .loss import sse_loss
from .memory import MemoryNeurons, memory_loop, memory_scan
from .model import MNN, StaticMLP, model_from_spec, model_for_config

__all__ = ["MemoryNeurons", "memory_loop", "memory_scan", "MNN", "StaticMLP", "model_from_spec", "model_for_config", "sse_loss"]
