"""The paper's lab: E1-E3, circle, ablation, optimizers, reproduce, plots, animations, results tables."""
