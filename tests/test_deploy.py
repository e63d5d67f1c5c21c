"""deploy/: every manifest parses, pins our Ray version, and names an entrypoint that exists."""

from __future__ import annotations

import re
import shlex
import tomllib
from pathlib import Path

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


def check_swarm_command(words: list[str]) -> None:
    """The command line must parse with the real CLI (run nothing)."""
    assert words[0] == "swarm", words
    args = build_parser().parse_args(words[1:])
    assert args.command in {"train"}, words


def test_there_are_manifests_for_ray_up_and_kuberay():
    names = {p.relative_to(DEPLOY).as_posix() for p in MANIFESTS}
    assert {"cluster.yaml", "kuberay/raycluster.yaml", "kuberay/rayjob.yaml"} <= names
    assert (DEPLOY / "Dockerfile").exists()


@pytest.mark.parametrize("path", MANIFESTS, ids=lambda p: p.name)
def test_each_manifest_parses_and_pins_our_image_and_ray(path):
    docs = [d for d in yaml.safe_load_all(path.read_text()) if d is not None]
    assert docs
    text = path.read_text()
    images = re.findall(r"image: (\S+)", text)
    assert images and all(i.startswith(f"uav-swarm:{package_version()}") for i in images)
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
