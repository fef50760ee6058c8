"""Training the network (paper section 3.1): nothing here is imported to use a trained one.

    trainer.py      train(): the setup and the iterations (full-batch or minibatch)
    run_folder.py   the run folder: metrics.csv, the checkpoints a resume reads back, summary.json, sse.png
    optim.py        the Goldstein step-size rule (and the CG / L-BFGS directions) as an Optimizer
    distributed.py  data-parallel training and dataset builds on torch.distributed
    launch.py       the worker of one rank and the local launcher of N ranks

The package imports none of them: import the module you need.
"""
