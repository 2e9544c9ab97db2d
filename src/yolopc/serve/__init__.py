"""The HTTP prediction service (``yolopc serve``): :func:`yolopc.serve.app.create_app`."""
