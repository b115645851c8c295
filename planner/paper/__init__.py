"""The paper's inner procedures (Algorithm 1 as published): SCA-GP trajectory, SCA-D.C. power.

:mod:`planner.paper._gp` (eq. ``gptransform``) and :mod:`planner.paper._dc`
(the D.C. power step) are private solver formulations (cvxpy stays inside
them); the alternation that calls them is :mod:`planner.alternation.alternate`.
They import only the model core (problem, model, evaluation, errors).
"""
