"""Simulation trials: drive a simulated world with a behaviour tree or a control loop and
collect ground truth (for tests, acceptance scripts and benchmarks alike).

Modules: :mod:`.common` (configuration, start-frame grids, coverage, the tree driver),
:mod:`.exploration` (frontier exploration with ground-truth mapping or SLAM in the loop),
:mod:`.navigation` (MCL tracking, replanning around a dynamic obstacle), :mod:`.grids`
(small synthetic worlds and mazes). Ground truth is used for evaluation only, and — where a
trial isolates planning from SLAM — for mapping (:class:`.exploration.GroundTruthWorld`).
"""
