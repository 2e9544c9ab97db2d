"""Training losses: box similarities (``iou``), target assignment (``assigner``, ``simota``,
``task_aligned``), the anchor check (``anchors``), the loss settings (``config``, importable
without torch) and the criterion (``criterion``)."""
