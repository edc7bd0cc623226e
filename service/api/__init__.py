"""The HTTP edge: routes, request parsing, problem responses, metrics, rendering."""
