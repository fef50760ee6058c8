"""The paper's lab (Daachi et al. 2003, section 4): the experiments run on the library.

    evaluate.py   Table 1 (SSE / SSET), E2 line tracking (Fig. 5), E3 runs (Figs. 6-8), the circle
    control/      E3's plants and controllers, the Cartesian circle of URDF arms, the MuJoCo plant
    reproduce.py  `mnn reproduce`: every table and figure, the ablation and the optimizer comparison
    plots.py      the figures
    animate.py    the E3 animations and filmstrips
    tables.py     the results tables of README.md and docs/results.md, from report.json files

No library module imports this package. It imports none of its modules.
"""
