"""The networks (paper section 3): memory neurons and the MNN, and the static MLP baseline.

    memory.py   the memory-neuron recurrence (scan, loop, one step)
    model.py    MNN / StaticMLP, the loss, the adjoint gradients, model_from_spec
"""

from .memory import MemoryNeurons, memory_loop, memory_scan
from .model import MNN, StaticMLP, model_from_spec, model_for_config, sse_loss

__all__ = ["MemoryNeurons", "memory_loop", "memory_scan", "MNN", "StaticMLP", "model_from_spec", "model_for_config", "sse_loss"]
