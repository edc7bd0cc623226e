# Optional: `pre-commit install` runs the checks of `make lint` before each commit. Local hooks
# calling the project's virtual environment (make test or make lint creates it), so pre-commit
# downloads nothing.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types_or: [python, pyi]
        files: ^(service|training|benchmarks|tests)/
      - id: ruff-format
        name: ruff format --check
        entry: .venv/bin/ruff format --check --force-exclude
        language: system
        types_or: [python, pyi]
        files: ^(service|training|benchmarks|tests)/
      - id: mypy
        name: mypy service/
        entry: .venv/bin/mypy service
        language: system
        pass_filenames: false
        files: ^service/.*\.py$
