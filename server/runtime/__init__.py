"""The live session runtime: one fixed-step loop per active session, one module per concern.

- ``interface``: the ``Runtime`` protocol the routes and the manager use (thread and process runtimes).
- ``session``: the session lifecycle (``SessionRuntime``): web-side calls and the loop, on the layers
  ``session_state`` (fields, snapshot, HUD), ``transitions`` (phase changes) and ``tick`` (one step).
- ``phases``: the session phases and the current trial's state.
- ``pacer``: tick deadlines and the catch-up policy.
- ``input_path``: input messages, the held keys and the dead-man.
- ``render_pump``: the view, drawn from a thread of its own.
- ``session_rows``: the rows a session writes; ``decision_rows``: a decision's compact long format.
- ``params``: the loop's parameters and model factories; ``warm_up``; ``gc_monitor``.
"""
