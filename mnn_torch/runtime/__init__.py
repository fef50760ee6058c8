"""The solvers that run a trained network, on the numerics of mnn_torch.solve and
mnn_torch.kinematics (which never import this package):

    network_ik.py  NetworkIK, what a user calls (mnn_torch.load: load_network_ik): solve, solve_path, step, export
    query.py       the network as a static map; query (network + Newton), query_seeded (from a seed)
    result.py      NetworkIKResult, SolutionSet
    seeded.py      the seeded routes (direct, proposals, steps, restarts), compiled or torch; solution sets
    path.py        solve_path: a path of poses as a joint trajectory, breaks named, alternatives
    lock.py        locked joints: the chain of the free joints, the solve over them
    starts.py      learned starts: the network on the target alone that proposes where Newton starts
    stream.py      SeededStream: one target per control tick (mnn_torch.solve.tick's compiled call)
"""
