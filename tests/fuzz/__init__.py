"""Property-based API fuzzing against the committed OpenAPI spec."""
