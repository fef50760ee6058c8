"""The paper's lab (Daachi et al. 2003, section 4): the experiments run on the library.

    evaluate.py   `mnn eval`: the library's figures (mnn_torch.evaluate: Table 1's SSE / SSET) and the
                  registered sections: E2 line tracking (Fig. 5), E3 runs (Figs. 6-8), the circle, tracking
    control/      E3's plants and controllers, the Cartesian circle of URDF arms, the MuJoCo plant
    reproduce.py  `mnn reproduce`: every table and figure, the ablation and the optimizer comparison
    plots.py      the figures
    animate.py    the E3 animations and filmstrips
    tables.py     the paper's results tables (README.md, docs/results.md) from report.json files

No library module imports this package. It imports none of its modules.
"""
