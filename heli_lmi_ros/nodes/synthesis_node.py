"""synthesis_node: computes K, L at start-up, latches them on /heli/gains, reports on /diagnostics.

With ``gains_file`` set it solves nothing: it loads that gains file (``heli-lmi synth --out``),
refuses it if it was made for another model, actuator model or control rate, has the wrong names or
shapes, a non-finite number or numbers edited under its digest, and computes every certificate again
on the configured model and loop (:func:`heli_lmi_ros.gains_file.load_gains_file`); it publishes the
file's gains only if they hold.

Gains are published only when usable (``SynthesisResult.ok``: certified mode "certified", paper mode
"optimal").  At start-up a failure (a refused gains file too) logs the one-line reason, publishes
an ERROR diagnostic and exits with status 1.  ``~/synthesize`` (std_srvs/Trigger) re-runs with the
current parameters on a worker thread, so the executor keeps serving diagnostics and the parameter
services during the solve (with ``gains_file``: reloads and re-certifies the file); the response says
the run started, the result comes on /diagnostics.  A failed re-synthesis keeps the previous gains
latched and says so (WARN "re-synthesis failed, previous gains kept").
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Mapping
from typing import Any

from std_srvs.srv import Trigger

from heli_lmi_ros import topics
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.gains_file import load_gains_file
from heli_lmi_ros.nodes.common import FACTORY, HeliNode, main_for
from heli_lmi_ros.pipeline import build_design, run_synthesis
from heli_lmi_ros.runtime.diagnostics import ERROR, SYNTHESIS, WARN, synthesis_status
from heli_lmi_ros.settings import DESIGN_PARAMS

PARAMS = (*DESIGN_PARAMS, "gains_file")


class SynthesisNode(HeliNode):
    """The gain synthesis of the module docstring."""

    def __init__(self) -> None:
        super().__init__("synthesis_node", PARAMS)
        self.gains_pub = self.publisher(topics.GAINS)  # in the vehicle's namespace
        self.status: tuple[int, str, str, dict[str, Any]] | None = None
        self.published = False  # gains are latched on /heli/gains
        self._worker: threading.Thread | None = None
        self._worker_lock = threading.Lock()
        self.create_service(Trigger, "~/synthesize", self._on_synthesize)
        self.create_timer(1.0, self._publish_diagnostics)
        ok, reason = self.synthesize(self.params)
        if not ok:
            self.get_logger().fatal(reason)
            # let DDS deliver the ERROR diagnostic before the process ends: the publisher was created for it
            # and matches its subscribers asynchronously, so the first copy can go to nobody
            for _ in range(5):
                time.sleep(0.1)
                self._publish_diagnostics()
            raise SystemExit(1)

    def synthesize(self, params: Mapping[str, Any]) -> tuple[bool, str]:
        """Solve with ``params`` (or load ``gains_file``); publish gains only if usable, else keep the previous ones.

        Returns
        -------
        ok : bool
            Gains were published.
        message : str
            The synthesis status message (one line; the reason of a failure).
        """
        path = params["gains_file"]
        t0 = time.perf_counter()
        try:
            design = build_design(params)
            if path:  # no SDP: the file's K, L, re-certified on this model and loop
                gains, certs = load_gains_file(path, design, params)
        except ConfigError as exc:
            # a refused file's reason already names it: "gains file F: <field> ..."
            reason = f"no gains published: {exc}" if path else f"invalid configuration: {exc}"
            if self.published:
                self._set_status((WARN, SYNTHESIS, f"re-synthesis failed, previous gains kept: {reason}", {}))
            else:
                self._set_status((ERROR, SYNTHESIS, reason, {"reason": str(exc)}))
            return False, reason
        if not path:  # the arbitrary-reference analysis SDP (seconds) feeds no diagnostic: not run here
            gains, certs = run_synthesis(design, arbitrary_references=False)
        self._set_status(synthesis_status(gains, certs, previous_kept=self.published))
        if not gains.ok:
            return False, self.status[2]
        s = design.system
        self.gains_pub.publish(FACTORY.gains(gains.K, gains.L, s.input_names, s.state_names, s.tracked, gains.lags))
        self.published = True
        source = f"from {path}, re-certified" if path else f"{gains.solve_time_s:.2f} s of solves"
        self.get_logger().info(
            f"{gains.mode} gains ({gains.status}) published: gamma={gains.gamma:.6g}, "
            f"||T_rz||inf={certs['hinf_norm']:.6g}, worst step-set |u|={max(certs['step_set_bound']):.4f}; "
            f"{source}, {time.perf_counter() - t0:.2f} s"
        )
        return True, self.status[2]

    def _resynthesize(self, params: Mapping[str, Any]) -> None:
        try:
            ok, message = self.synthesize(params)
        except Exception as exc:  # noqa: BLE001 - a worker thread must report, not die silently
            ok, message = False, f"re-synthesis crashed: {type(exc).__name__}: {exc}"
            self._set_status((WARN if self.published else ERROR, SYNTHESIS, message, {}))
        if ok:  # one severity per call site (rclpy refuses a call whose severity changes)
            self.get_logger().info(message)
        else:
            self.get_logger().error(message)

    def _on_synthesize(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._worker_lock:
            if self._worker is not None and self._worker.is_alive():
                response.success, response.message = False, "a re-synthesis is already running"
                return response
            self._worker = threading.Thread(
                target=self._resynthesize, args=(self.params,), name="synthesis", daemon=True
            )
            self._worker.start()
        response.success = True
        response.message = "re-synthesis started; the result comes on /diagnostics (and /heli/gains if usable)"
        return response

    def _set_status(self, status: tuple[int, str, str, dict[str, Any]]) -> None:
        self.status = status
        self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        status = self.status
        if status is not None:
            self.publish_statuses([status])


def main(args: list[str] | None = None) -> int:
    """Run the synthesis node; return the exit code of :func:`main_for`."""
    return main_for(SynthesisNode, args)


if __name__ == "__main__":
    sys.exit(main())
