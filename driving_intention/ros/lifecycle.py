"""The predictor as a managed (lifecycle) node: ``ros2 run driving_intention predictor_lifecycle``.

For stacks that bring their nodes up in order (Autoware, Nav2's lifecycle manager). The node starts
unconfigured, with its parameters declared and its lifecycle services up
(``<node>/change_state``, ``get_state``, ...):

- configure: parameters checked, model and lane map loaded, publishers created (inactive). A bad
  parameter or file fails the transition with the reason logged; the node stays up, unconfigured.
- activate: the input subscriptions and the timer live, the publishers publish ("predictor ready").
- deactivate: no input taken, no output; every vehicle's window is kept for the next activate.
- cleanup: back to unconfigured (publishers, model, lane map and windows released).
- shutdown (also on SIGINT / SIGTERM): cleanup, then finalized.

Parameters are the plain node's (ros/parameters.py), read at configure; the live ones can be set
in any state.
"""
from __future__ import annotations

import traceback

from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from .node import NODE_NAME, PredictorShell
from .parameters import StartupError
from .spin import run


class LifecyclePredictorNode(PredictorShell, LifecycleNode):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._active = False
        self._declare()
        self._guard_change_state()
        self.get_logger().info("predictor (lifecycle) unconfigured: waiting for the configure transition")

    def _guard_change_state(self) -> None:
        """rclpy's change_state service raises on a transition the current state does not offer (activate
        while unconfigured), which would end the process; answer it with success = false instead."""
        srv = getattr(self, "_service_change_state", None)
        if srv is None:
            return
        inner = srv.callback

        def guarded(request, response):
            try:
                return inner(request, response)
            except Exception as exc:  # noqa: BLE001 - a caller's mistake must not end the node
                label = self._state_machine.current_state[1]
                self.get_logger().warning(f"transition {request.transition.id} {request.transition.label!r} "
                                          f"refused in state {label}: {' '.join(str(exc).split())}")
                response.success = False
                return response
        srv.callback = guarded

    # publishers are lifecycle publishers: they publish only while the node is active
    def _new_publisher(self, msg_type, topic, qos_profile):
        pub = self.create_lifecycle_publisher(msg_type, topic, qos_profile)
        if self._active:                       # e.g. publish_markers switched on while active
            pub.on_activate(None)
        return pub

    def _drop_publisher(self, pub) -> None:
        self.destroy_lifecycle_publisher(pub)

    def _failed(self, step: str, exc: Exception) -> TransitionCallbackReturn:
        if isinstance(exc, StartupError):
            self.get_logger().error(f"{step} failed: {exc}")
        else:
            self.get_logger().error(f"{step} failed: unexpected {type(exc).__name__}: {exc}\n{traceback.format_exc()}")
        return TransitionCallbackReturn.FAILURE

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._configure()
        except Exception as exc:  # noqa: BLE001 - the transition fails, the node stays up (unconfigured)
            self.predictor = None
            return self._failed("configure", exc)
        self.get_logger().info(f"configured: model {self.model_id}, lane map {self.lane_map.name!r}")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._activate()
        except Exception as exc:  # noqa: BLE001 - back to inactive
            return self._failed("activate", exc)
        self._active = True
        return super().on_activate(state)          # the lifecycle publishers publish from now on

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._deactivate()
        self._active = False
        self.get_logger().info(f"deactivated: no input, no output; {self.predictor.tracked} vehicles' windows kept")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._cleanup()
        self.get_logger().info("cleaned up: unconfigured")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._cleanup()
        self._active = False
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._cleanup()
        self._active = False
        return TransitionCallbackReturn.SUCCESS

    def finish(self) -> None:
        """On SIGINT / SIGTERM: the shutdown transition from whatever state the node is in."""
        if self._state_machine.current_state[1] != "finalized":
            self.trigger_shutdown()


def main(argv=None) -> int:
    return run(LifecyclePredictorNode, argv, "predictor_lifecycle")


if __name__ == "__main__":
    import sys
    sys.exit(main())
