"""Model kinds: one ``Kind`` record per kind in one registry (``service.kinds.registry``)."""
