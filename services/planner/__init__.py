"""The planner: manifold estimation and manifold-constrained A* with receding-horizon execution.

Core (no I/O, no Zenoh): ``manifold`` (n, b per traversable centroid), ``graph`` (successor
tables per map version), ``astar``, ``goals`` (goal test, heuristics), ``visibility`` (goal
states from which a target is seen), ``frames`` (state, body and camera frames), ``planner``
(the facade), ``horizon`` (the receding-horizon state machine). ``node`` is the service.
"""
