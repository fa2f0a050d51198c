"""The reference methods of the tables: geometric monocular VO (`geometric`, scaled by the road plane in
`groundplane`) and the trivial zero-motion and constant-velocity trajectories (`trivial`).

Methods, not metrics: they write trajectories that `pipeline.evaluation` scores like any network's.
"""
