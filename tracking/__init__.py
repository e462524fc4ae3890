"""The stereo differentiable-rendering tracker and what it needs (``rtd track``, ``rtd segment``,
``rtd calibrate``).

* :mod:`tracking.silhouette` (+ ``_edges``): the CPU differentiable silhouette renderer (exact coverage,
  edge antialiasing gradients), with known occluders (:mod:`tracking.occluders`);
* :mod:`tracking.losses`: Tversky, soft Dice, the distance-transform loss;
* :mod:`tracking.motion`: the paper's motion-adaptive regimes; :mod:`tracking.config`: tracker parameters;
* :mod:`tracking.objective` (+ ``_view_loss``): the stereo loss and its gradient in ``T_cam_base``, compiled
  (what the tracker evaluates; the autograd path above is its reference);
* :mod:`tracking.tracker`: :class:`~tracking.tracker.StereoTracker` (AdamW steps per frame on ``T_cam_base``;
  :mod:`tracking.optim`, ``_twist``);
* :mod:`tracking.run` + :mod:`tracking.pipeline`: a whole sequence, decode / segment / optimise overlapped;
  :mod:`tracking.live`: a recording in progress (``rtd track --follow``);
* :mod:`tracking.segment`: segmenters (the probabilities on disk are read by :mod:`robotrack_data.masks`);
* :mod:`tracking.calibrate`: static registration from depth (ICP) refined by differentiable rendering.

It builds on :mod:`robotrack_data.robot`, :mod:`robotrack_data.geometry` and :mod:`robotrack_data.camera`.
"""
