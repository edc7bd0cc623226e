"""Kubernetes manifests and the Compose file, checked offline against vendored schemas.

The schemas under schemas/ are hand-written subsets of the Kubernetes API and the Compose
Specification (only the fields this project uses; unknown fields are refused, so a typo such
as ``readinesProbe`` fails). Cross-checks tie the files together: selectors, ports, probes,
the HPA target and the shutdown budget.
"""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path
from typing import Any

import pytest
import yaml

jsonschema = pytest.importorskip(
    "jsonschema", reason="jsonschema is needed to validate the manifests (test extra)"
)
from referencing import Registry, Resource  # noqa: E402  (installed with jsonschema)

ROOT = Path(__file__).resolve().parents[2]
K8S = ROOT / "deploy" / "k8s"
SCHEMAS = Path(__file__).resolve().parent / "schemas"
SCHEMA_FOR_KIND = {
    ("apps/v1", "Deployment"): "deployment-apps-v1.json",
    ("v1", "Service"): "service-v1.json",
    ("v1", "Namespace"): "namespace-v1.json",
    ("autoscaling/v2", "HorizontalPodAutoscaler"): "hpa-autoscaling-v2.json",
    ("kustomize.config.k8s.io/v1beta1", "Kustomization"): "kustomization-v1beta1.json",
}


def _registry() -> Registry:
    resources = []
    for path in SCHEMAS.glob("*.json"):
        schema = json.loads(path.read_text())
        resources.append((schema["$id"], Resource.from_contents(schema)))
    return Registry().with_resources(resources)


REGISTRY = _registry()


def _validator(schema_file: str) -> jsonschema.Draft202012Validator:
    schema = json.loads((SCHEMAS / schema_file).read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema, registry=REGISTRY)


def _errors(doc: dict[str, Any]) -> list[str]:
    key = (doc.get("apiVersion"), doc.get("kind"))
    if key not in SCHEMA_FOR_KIND:
        return [f"no vendored schema for {key}"]
    validator = _validator(SCHEMA_FOR_KIND[key])
    return [
        f"{'/'.join(map(str, e.absolute_path)) or '(root)'}: {e.message}"
        for e in validator.iter_errors(doc)
    ]


def _load_all(path: Path) -> list[dict[str, Any]]:
    return [d for d in yaml.safe_load_all(path.read_text()) if d is not None]


@pytest.fixture(scope="module")
def kustomization() -> dict[str, Any]:
    (doc,) = _load_all(K8S / "kustomization.yaml")
    return doc


@pytest.fixture(scope="module")
def docs(kustomization: dict[str, Any]) -> dict[str, dict[str, Any]]:
    by_kind: dict[str, dict[str, Any]] = {}
    for rel in kustomization["resources"]:
        for doc in _load_all(K8S / rel):
            assert doc["kind"] not in by_kind, f"two {doc['kind']} objects"
            by_kind[doc["kind"]] = doc
    return by_kind


def _container(deployment: dict[str, Any]) -> dict[str, Any]:
    (container,) = deployment["spec"]["template"]["spec"]["containers"]
    return container


def test_every_vendored_schema_is_a_valid_schema() -> None:
    for path in SCHEMAS.glob("*.json"):
        jsonschema.Draft202012Validator.check_schema(json.loads(path.read_text()))


def test_kustomization_is_valid_and_lists_every_manifest(kustomization: dict[str, Any]) -> None:
    assert _errors(kustomization) == []
    listed = set(kustomization["resources"])
    on_disk = {p.name for p in K8S.glob("*.yaml")} - {"kustomization.yaml"}
    assert listed == on_disk
    for rel in listed:
        assert (K8S / rel).is_file(), rel


def test_every_manifest_matches_its_schema(docs: dict[str, dict[str, Any]]) -> None:
    assert {"Deployment", "Service", "HorizontalPodAutoscaler"} <= set(docs)
    for kind, doc in docs.items():
        assert _errors(doc) == [], kind


@pytest.mark.parametrize(
    ("mutate", "fragment"),
    [
        (lambda d: d["spec"]["template"]["spec"]["containers"][0].pop("resources"), "resources"),
        (
            lambda d: d["spec"]["template"]["spec"]["containers"][0].update(
                readinesProbe=d["spec"]["template"]["spec"]["containers"][0].pop("readinessProbe")
            ),
            "readinesProbe",
        ),
        (
            lambda d: d["spec"]["template"]["spec"]["containers"][0]["ports"][0].update(
                containerPort="8080"
            ),
            "containerPort",
        ),
        (
            lambda d: d["spec"]["template"]["spec"]["containers"][0]["resources"]["limits"].update(
                cpu="two"
            ),
            "cpu",
        ),
        (lambda d: d.update(apiVersion="extensions/v1beta1"), "apiVersion"),
    ],
    ids=["no-resources", "probe-typo", "port-as-string", "bad-quantity", "old-api"],
)
def test_schema_catches_broken_deployments(
    docs: dict[str, dict[str, Any]], mutate: Any, fragment: str
) -> None:
    broken = copy.deepcopy(docs["Deployment"])
    mutate(broken)
    validator = _validator("deployment-apps-v1.json")
    messages = [f"{list(e.absolute_path)} {e.message}" for e in validator.iter_errors(broken)]
    assert any(fragment in m for m in messages), messages


def test_selectors_and_ports_line_up(docs: dict[str, dict[str, Any]]) -> None:
    deployment, service = docs["Deployment"], docs["Service"]
    pod_labels = deployment["spec"]["template"]["metadata"]["labels"]
    assert deployment["spec"]["selector"]["matchLabels"].items() <= pod_labels.items()
    assert service["spec"]["selector"].items() <= pod_labels.items()
    container = _container(deployment)
    port_names = {p.get("name"): p["containerPort"] for p in container["ports"]}
    for port in service["spec"]["ports"]:
        target = port["targetPort"]
        assert target in port_names or target in port_names.values()
    env = {e["name"]: e.get("value") for e in container["env"]}
    assert int(env["SEXTANT_PORT"]) in port_names.values()
    assert env["SEXTANT_HOST"] == "0.0.0.0"


def test_probes_use_the_health_endpoints(docs: dict[str, dict[str, Any]]) -> None:
    container = _container(docs["Deployment"])
    names = {p.get("name") for p in container["ports"]} | {
        p["containerPort"] for p in container["ports"]
    }
    assert container["readinessProbe"]["httpGet"]["path"] == "/readyz"
    assert container["livenessProbe"]["httpGet"]["path"] == "/healthz"
    for probe in ("readinessProbe", "livenessProbe", "startupProbe"):
        if probe in container:
            assert container[probe]["httpGet"]["port"] in names, probe


def test_shutdown_fits_the_grace_period(docs: dict[str, dict[str, Any]]) -> None:
    pod = docs["Deployment"]["spec"]["template"]["spec"]
    container = _container(docs["Deployment"])
    command = container["lifecycle"]["preStop"]["exec"]["command"]
    assert command[0] == "sleep"
    drain_s = float(command[1])
    env = {e["name"]: e.get("value") for e in container["env"]}
    service_grace_s = float(env.get("SEXTANT_SHUTDOWN_GRACE_S", 10))
    assert drain_s + service_grace_s < pod["terminationGracePeriodSeconds"]


def test_hpa_targets_the_deployment_which_leaves_replicas_to_it(
    docs: dict[str, dict[str, Any]],
) -> None:
    hpa, deployment = docs["HorizontalPodAutoscaler"], docs["Deployment"]
    ref = hpa["spec"]["scaleTargetRef"]
    assert (ref["apiVersion"], ref["kind"], ref["name"]) == (
        deployment["apiVersion"],
        deployment["kind"],
        deployment["metadata"]["name"],
    )
    assert 1 <= hpa["spec"]["minReplicas"] <= hpa["spec"]["maxReplicas"]
    assert "replicas" not in deployment["spec"]
    # Utilization is measured against requests: the pods must request CPU.
    assert "cpu" in _container(deployment)["resources"]["requests"]


def test_pod_runs_unprivileged(docs: dict[str, dict[str, Any]]) -> None:
    pod = docs["Deployment"]["spec"]["template"]["spec"]
    assert pod["securityContext"]["runAsNonRoot"] is True
    assert pod["securityContext"]["runAsUser"] != 0
    security = _container(docs["Deployment"])["securityContext"]
    assert security["allowPrivilegeEscalation"] is False


def test_kustomization_image_names_the_deployment_image(
    kustomization: dict[str, Any], docs: dict[str, dict[str, Any]]
) -> None:
    image = _container(docs["Deployment"])["image"]
    names = {i["name"] for i in kustomization.get("images", [])}
    assert image.split(":")[0] in names


# --- Compose ---------------------------------------------------------------------------


def test_compose_file_is_valid_and_consistent() -> None:
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    validator = _validator("compose.json")
    assert [e.message for e in validator.iter_errors(compose)] == []
    service = compose["services"]["sextant"]
    env = service["environment"]
    assert env["SEXTANT_HOST"] == "0.0.0.0"
    port = str(env["SEXTANT_PORT"])
    assert any(p.endswith(f":{port}") for p in service["ports"])
    assert any(v["target"] == env["SEXTANT_STORE"] for v in service["volumes"])
    health = " ".join(service["healthcheck"]["test"])
    assert re.search(rf"127\.0\.0\.1:{port}/healthz", health)
    assert service["deploy"]["resources"]["limits"]["cpus"]
