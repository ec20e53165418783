"""An example crowdjax plugin package (``examples/crowdjax_kf``): importing it registers

* the predictor ``kf``: a constant-velocity Kalman filter per agent, ``num_samples`` futures
  drawn from its posterior (:mod:`crowdjax_kf.kalman`);
* the controller ``stop-and-go``: straight at the goal, stopping while a predicted person comes
  too close to the path (:mod:`crowdjax_kf.stop_and_go`).

Installed (``pip install examples/crowdjax_kf``), it is found through the entry-point group
``crowdjax.plugins``; without installing, ``crowdjax run --plugin crowdjax_kf`` with the folder on
``PYTHONPATH`` does the same.
"""

from crowdjax_kf import kalman, stop_and_go  # noqa: F401  (register kf and stop-and-go)
