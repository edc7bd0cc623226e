"""Dynamic batching: bounded queues, batch formation, the inference thread."""
