"""Write the committed ``openapi.yaml``: ``python -m service.api.spec > openapi.yaml``."""

from __future__ import annotations

import json
import sys
from typing import Any

from service.api.app import openapi_spec


def dump_yaml(spec: dict[str, Any]) -> str:
    try:
        import yaml
    except ImportError:  # JSON is valid YAML; keep the tool usable without PyYAML
        return json.dumps(spec, indent=2) + "\n"
    return str(yaml.safe_dump(spec, sort_keys=False, allow_unicode=True, width=100))


def main() -> int:
    sys.stdout.write(dump_yaml(openapi_spec()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
