"""Shoots followed across video frames: identities, one pick per shoot (``yolopc track``).

- :mod:`yolopc.track.tracker`: :class:`ShootTracker`, the ``trackers`` library's association
  plus keypoint smoothing along each track;
- :mod:`yolopc.track.summary`: :class:`TrackBook`, a sequence's tracks, their voted grade and
  best view (``tracks.json``);
- :mod:`yolopc.track.run`: :class:`TrackRun`, predictor and tracker over videos and folders of
  frames.
"""
