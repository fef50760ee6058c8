"""Exports of a trained network, each with the metadata a caller needs.

- :mod:`mnn_torch.export.step`: the single step of a box or planar network for control loops
  (ONNX, TorchScript, a lean numpy step), the memory state as explicit inputs and outputs;
- :mod:`mnn_torch.export.seeded`: a seeded network, q from (x, z, seed) with the input coding
  inside the file;
- :mod:`mnn_torch.export.ops`: the torch operations the seeded coding is written in so that it
  exports to ONNX as plain arithmetic.

The formats and their metadata: docs/formats.md.
"""

from __future__ import annotations

from .step import EXTENSIONS, ExportError, ExportInfo, FORMATS, NumpyStep, StepModule, check_export, export_metadata, export_model, export_onnx, export_torchscript, format_for, io_names, onnx_session, run_onnx_sequence, run_torch_sequence
from .seeded import NumpySeededStep, SEEDED_INPUTS, SEEDED_OUTPUTS, SeededCoding, SeededStepModule, check_seeded_export, export_seeded, run_seeded_export, seeded_check_inputs, seeded_constants, seeded_metadata, seeded_reference

__all__ = ["EXTENSIONS", "FORMATS", "ExportError", "ExportInfo", "StepModule", "NumpyStep", "check_export", "io_names", "export_metadata", "format_for", "export_model", "export_onnx", "export_torchscript", "onnx_session", "run_onnx_sequence", "run_torch_sequence", "SEEDED_INPUTS", "SEEDED_OUTPUTS", "SeededCoding", "SeededStepModule", "NumpySeededStep", "seeded_constants", "seeded_metadata", "seeded_reference", "export_seeded", "run_seeded_export", "seeded_check_inputs", "check_seeded_export"]
