"""Engagement design: the optimal pressure-schedule OCP and its ramp baselines.

``limits`` computes the engagement limits once; ``problem`` states the OCP
(phases, constraints, cost); ``transcription`` collocates it into a list of
stages on one decision layout; ``stages`` (IPOPT, stage-wise derivatives) and
``stage_order`` (fatrop) make NLPs of that list; ``solvers`` holds the solver
options and calls; ``results`` the typed results; ``baselines`` the ramps and
the single-shooting baseline; ``diagnosis`` names the binding limit of an
infeasible design from a ramp grid; ``ocp`` puts them together
(``optimize_schedule``, ``pareto_front``).  See docs/ocp.md.
"""
