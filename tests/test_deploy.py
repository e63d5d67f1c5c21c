"""deploy/: every manifest parses, pins our Ray version, and names an entrypoint that exists."""

from __future__ import annotations

import re
import shlex
import tomllib
from pathlib import Path
from typing import Any

import pytest
import ray
import yaml

from services.cli import build_parser

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"
MANIFESTS = sorted(DEPLOY.rglob("*.yaml"))


def pinned_ray() -> str:
    deps = tomllib.loads((DEPLOY.parent / "pyproject.toml").read_text())["project"]["dependencies"]
    (spec,) = [d for d in deps if d.startswith("ray")]
    return spec.split("==")[1]


def package_version() -> str:
    return tomllib.loads((DEPLOY.parent / "pyproject.toml").read_text())["project"]["version"]


def check_swarm_command(words: list[str], commands: frozenset[str] = frozenset({"train"})) -> Any:
    """The command line must parse with the real CLI (run nothing); its parsed arguments."""
    assert words[0] == "swarm", words
    args = build_parser().parse_args(words[1:])
    assert args.command in commands, words
    return args


def test_there_are_manifests_for_ray_up_and_kuberay():
    names = {p.relative_to(DEPLOY).as_posix() for p in MANIFESTS}
    assert {
        "cluster.yaml",
        "kuberay/raycluster.yaml",
        "kuberay/rayjob.yaml",
        "kubernetes/control-plane.yaml",
    } <= names
    assert (DEPLOY / "Dockerfile").exists()


@pytest.mark.parametrize("path", MANIFESTS, ids=lambda p: p.name)
def test_each_manifest_parses_and_pins_our_image_and_ray(path):
    docs = [d for d in yaml.safe_load_all(path.read_text()) if d is not None]
    assert docs
    text = path.read_text()
    images = re.findall(r"image: (\S+)", text)
    ours = [i for i in images if i.startswith("uav-swarm:")]
    assert ours and all(i.startswith(f"uav-swarm:{package_version()}") for i in ours)
    for other in set(images) - set(ours):  # a third party's, pinned to a release
        assert re.fullmatch(r"postgres:\d+\.\d+", other), other
    for version in re.findall(r'rayVersion: "([^"]+)"', text):
        assert version == pinned_ray() == ray.__version__


def test_cluster_launcher_config_has_what_ray_up_needs():
    cfg = yaml.safe_load((DEPLOY / "cluster.yaml").read_text())
    for key in ("cluster_name", "provider", "available_node_types", "head_node_type"):
        assert key in cfg, key
    assert cfg["head_node_type"] in cfg["available_node_types"]
    assert any("ray start --head" in c for c in cfg["head_start_ray_commands"])


def test_kuberay_manifests_are_a_raycluster_and_a_rayjob_with_a_real_entrypoint():
    cluster = next(yaml.safe_load_all((DEPLOY / "kuberay" / "raycluster.yaml").read_text()))
    assert (cluster["apiVersion"], cluster["kind"]) == ("ray.io/v1", "RayCluster")
    assert cluster["spec"]["workerGroupSpecs"][0]["template"]["spec"]["containers"]
    job = yaml.safe_load((DEPLOY / "kuberay" / "rayjob.yaml").read_text())
    assert (job["apiVersion"], job["kind"]) == ("ray.io/v1", "RayJob")
    check_swarm_command(shlex.split(job["spec"]["entrypoint"]))


def test_dockerfile_base_is_the_pinned_ray_and_its_cmd_is_a_real_command():
    text = (DEPLOY / "Dockerfile").read_text()
    base = re.search(r"ARG BASE=rayproject/ray:(\S+)-py311", text)
    assert base and base.group(1) == pinned_ray()
    assert "torch==2.13.0" in text
    cmd = re.search(r"^CMD (\[.*\])$", text, re.M)
    assert cmd
    check_swarm_command(yaml.safe_load(cmd.group(1)))


def test_every_job_submit_line_in_the_docs_is_a_real_command():
    lines = []
    for path in [
        DEPLOY / "README.md",
        DEPLOY / "cluster.yaml",
        DEPLOY / "kuberay" / "raycluster.yaml",
    ]:
        text = re.sub(r"\\\n#?\s*", " ", path.read_text())  # join continued (comment) lines
        for m in re.finditer(r"ray job submit .*? -- +(swarm [^\n]+)", text):
            lines.append(shlex.split(m.group(1)))
    assert len(lines) >= 3
    for words in lines:
        check_swarm_command(words)


def by_kind(path: Path) -> dict[tuple[str, str], dict[str, Any]]:
    docs = [d for d in yaml.safe_load_all(path.read_text()) if d is not None]
    return {(d["kind"], d["metadata"]["name"]): d for d in docs}


def test_the_control_plane_manifests_run_two_replicas_on_postgres_beside_the_raycluster():
    from services.control.database import parse_database_url

    objects = by_kind(DEPLOY / "kubernetes" / "control-plane.yaml")
    ray_objects = by_kind(DEPLOY / "kuberay" / "raycluster.yaml")
    deployment = objects[("Deployment", "uav-swarm-control")]
    assert deployment["spec"]["replicas"] == 2
    pod = deployment["spec"]["template"]
    assert (
        deployment["spec"]["selector"]["matchLabels"].items() <= pod["metadata"]["labels"].items()
    )
    (container,) = pod["spec"]["containers"]
    args = check_swarm_command(container["command"], frozenset({"serve"}))
    # It joins the RayCluster's head through its client port, and serves on its container port.
    (cluster_name,) = [name for kind, name in ray_objects if kind == "RayCluster"]
    head = ray_objects[("RayCluster", cluster_name)]["spec"]["headGroupSpec"]["template"]
    client_ports = {p["containerPort"] for p in head["spec"]["containers"][0]["ports"]}
    assert args.ray_address == f"ray://{cluster_name}-head-svc:10001" and 10001 in client_ports
    ports = {p["name"]: p["containerPort"] for p in container["ports"]}
    assert ports["http"] == args.port and args.host == "0.0.0.0"
    for probe in ("readinessProbe", "livenessProbe"):
        assert container[probe]["httpGet"] == {"path": "/healthz", "port": "http"}
    # The Service selects these pods and forwards to that port.
    service = objects[("Service", "uav-swarm-control")]
    assert service["spec"]["selector"].items() <= pod["metadata"]["labels"].items()
    assert service["spec"]["ports"][0]["targetPort"] == "http"
    # The database URL and the token come from the Secret, which holds both.
    env = {e["name"]: e for e in container["env"]}
    secret = objects[("Secret", "uav-swarm-control")]["stringData"]
    for name, key in (("SWARM_DATABASE_URL", "database-url"), ("SWARM_TOKEN", "token")):
        ref = env[name]["valueFrom"]["secretKeyRef"]
        assert ref == {"name": "uav-swarm-control", "key": key} and secret[key]
    assert len(secret["token"]) >= 8  # what the settings ask of a token
    url = parse_database_url(secret["database-url"])
    assert url.drivername == "postgresql+psycopg"
    # ... naming the PostgreSQL Service of the StatefulSet, with the StatefulSet's password.
    postgres = objects[("StatefulSet", "uav-swarm-postgres")]
    db_service = objects[("Service", postgres["spec"]["serviceName"])]
    assert url.host == db_service["metadata"]["name"] and url.port == 5432
    db_pod = postgres["spec"]["template"]
    assert db_service["spec"]["selector"].items() <= db_pod["metadata"]["labels"].items()
    db_env = {e["name"]: e for e in db_pod["spec"]["containers"][0]["env"]}
    assert (db_env["POSTGRES_USER"]["value"], db_env["POSTGRES_DB"]["value"]) == (
        url.username,
        url.database,
    )
    ref = db_env["POSTGRES_PASSWORD"]["valueFrom"]["secretKeyRef"]
    assert objects[("Secret", ref["name"])]["stringData"][ref["key"]] == url.password
    # The replicas read the run folders the head writes: one claim, shared.
    claim = pod["spec"]["volumes"][0]["persistentVolumeClaim"]["claimName"]
    pvc = ray_objects[("PersistentVolumeClaim", claim)]
    assert "ReadWriteMany" in pvc["spec"]["accessModes"]
    head_claims = {v["persistentVolumeClaim"]["claimName"] for v in head["spec"]["volumes"]}
    assert claim in head_claims
    mount = container["volumeMounts"][0]["mountPath"]
    assert str(args.data_dir) == mount
