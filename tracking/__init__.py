"""The stereo differentiable-rendering tracker (``rtd track``).

Filled by the tracker issue: differentiable silhouette renderer, Tversky/Dice/distance losses, SE(3)
pose increments and the motion-adaptive AdamW tracker. It builds on :mod:`robotrack_data.robot`,
:mod:`robotrack_data.geometry` and :mod:`robotrack_data.camera`.
"""
