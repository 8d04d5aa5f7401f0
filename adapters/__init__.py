"""Snapshot adapters, one module per simulator family (``sva_gym.adapters.*``).

Nothing here is imported by ``import sva_gym``: the registry in
:mod:`sva_gym.sim.snapshots` imports a module the first time an env of its family
is snapshotted, and each module imports its simulator inside itself.
"""
