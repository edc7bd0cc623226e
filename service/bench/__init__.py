"""``sextant bench``: a bounded HTTP load generator for the pose API and its report."""
