"""Planning: from decoded state to a speed plan for the next 3 km, every 50 m.

``accumulate`` (signals -> one primitive per 50 m), ``store`` (the trip's primitives),
``road`` (route, position and look-ahead), ``sampling`` (past sample primitives),
``futures`` (x^2 candidate speed profiles), ``predictor`` (the interface) and ``predict``
(the ONNX predictor: the one place that runs onnxruntime), ``optimize`` (fuel + speed
cost), ``planner`` (one planning step), ``types`` (``Plan``, ``PlanningError``); ``pcc``
and ``dp``: the physics-model planner and its dynamic-programming engine; ``testing``:
test doubles for the chain, never used by the shipped planner.

May import: ``gateway.errors``, ``gateway.features``, ``gateway.state``. Time is always
an argument here: nothing reads a clock.
"""
