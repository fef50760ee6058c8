"""`mnn bench`: the performance figures of the implementation, beside its peers, and the
markdown tables of docs/ made from them.

One section per module: :mod:`.planar` (the paper's arm: recurrence, batched IK, latency,
dataset build, animations), :mod:`.ddp` (data-parallel training), :mod:`.spatial` (the Panda
pose task, chain FK + Jacobian), :mod:`.workspace` (seeded solving over the whole workspace, with
:mod:`.solutions` and :mod:`.stream`), :mod:`.criteria`, :mod:`.paths` and :mod:`.collision`;
:mod:`.run` runs the sections asked for, :mod:`.tables` renders their JSON as markdown
(``python -m mnn_cli.bench.tables``), :mod:`.peers` wraps TRAC-IK and :mod:`.common` holds what
the sections share.
"""
