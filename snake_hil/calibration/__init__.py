"""``snake-hil calibrate``: fit the plant's ``[plant]`` fidelity keys to a recorded run.

A lab records a run on its robot (robot mode: ``log.csv`` has the measured head pose and joint
angles, ``commands.csv`` what was sent and when) and asks which plant predicts it. The fit is by
multiple shooting (:mod:`~snake_hil.calibration.prediction`): the recording is cut into short
windows; each window starts the plant at the measured state, replays the recorded commands at
their recorded times and compares the predicted w, phi, psi with the measured ones over the
window -- a chaotic gait then cannot make the comparison meaningless, as one long simulation
would. CMA-ES (``cma``) minimises the summed squared prediction error, its evaluations in parallel
on the sweep's backends (worker processes here, a Ray cluster with an address); a key the data
cannot determine is refused before the fit (:mod:`~snake_hil.calibration.fitting`); each fitted
value gets an interval from a bootstrap over the windows; the result is a ``[plant]`` section
and a report (:mod:`~snake_hil.calibration.report`).
"""

from __future__ import annotations

from snake_hil.calibration.fitting import CalibrationError, CalibrationResult, calibrate
from snake_hil.calibration.recording import Recording, load_recording

__all__ = ["CalibrationError", "CalibrationResult", "Recording", "calibrate", "load_recording"]
