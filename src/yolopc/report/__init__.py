"""``yolopc report``: the paper's tables and figures for one or more models on one split."""
