"""The networks (paper section 3): memory neurons and the MNN, and the static MLP baseline.

    memory.py   the memory-neuron recurrence (scan, loop, one step)
    model.py    MNN / StaticMLP, the loss, the adjoint gradients, build_model
"""

from .memory import MemoryNeurons, memory_loop, memory_scan
from .model import MNN, StaticMLP, build_model, make_model, sse_loss

__all__ = ["MemoryNeurons", "memory_loop", "memory_scan", "MNN", "StaticMLP", "build_model", "make_model", "sse_loss"]
