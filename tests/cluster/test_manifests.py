"""cluster/ files and docs/cluster.md agree with the code: same entry point, same flags, valid configs."""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

import pytest
import yaml

from datagen.commands import generate
from datagen.config import load_job_config

REPO = Path(__file__).resolve().parents[2]


def _generate_commands(text: str) -> list[list[str]]:
    text = re.sub(r"\\\n\s*#?\s*", " ", text)  # join shell line continuations (also inside comments)
    out = []
    for m in re.finditer(r"mpigen generate([^\n`]*)", text):
        out.append(shlex.split(m.group(1).split("#")[0]))
    return out


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="mpigen generate", exit_on_error=False)
    generate.add_arguments(parser)
    return parser.parse_args(argv)


def _check(argv: list[str]) -> argparse.Namespace:
    assert all(a in generate.FLAGS for a in argv if a.startswith("--")), argv
    args = _parse(argv)
    if args.config:
        path = REPO / "configs" / Path(args.config).name  # /configs/ is the configmap of configs/
        assert path.exists(), args.config
        load_job_config(str(path))
    return args


def test_kuberay_rayjob():
    doc = yaml.safe_load((REPO / "cluster" / "kuberay-rayjob.yaml").read_text())
    assert doc["kind"] == "RayJob" and doc["apiVersion"] == "ray.io/v1"
    entry = shlex.split(doc["spec"]["entrypoint"])
    assert entry[:2] == ["mpigen", "generate"]
    args = _check(entry[2:])
    assert args.address == "auto" and args.resume and args.out.startswith("s3://")
    head = doc["spec"]["rayClusterSpec"]["headGroupSpec"]
    assert head["rayStartParams"]["num-cpus"] == "0"
    # the unauthenticated job API stays inside the head pod (the submitter is its sidecar)
    assert head["rayStartParams"]["dashboard-host"] == "127.0.0.1"
    assert doc["spec"]["submissionMode"] == "SidecarMode"
    assert "0.0.0.0" not in yaml.safe_dump(doc)
    import ray

    assert doc["spec"]["rayClusterSpec"]["rayVersion"] == ray.__version__


def test_aws_launcher():
    text = (REPO / "cluster" / "aws.yaml").read_text()
    doc = yaml.safe_load(text)
    assert doc["provider"]["type"] == "aws"
    assert doc["available_node_types"][doc["head_node_type"]]["resources"]["CPU"] == 0
    assert any("pip install" in c and "mpigen" in c for c in doc["setup_commands"])
    assert all("ray start" in c or "ray stop" in c for c in doc["head_start_ray_commands"] + doc["worker_start_ray_commands"])
    cmds = _generate_commands(text)
    assert cmds, "aws.yaml documents the submit command"
    for argv in cmds:
        args = _check(argv)
        assert args.address == "auto"


@pytest.mark.parametrize("doc", ["docs/cluster.md", "configs/paper.yaml"])
def test_documented_commands_parse(doc):
    cmds = _generate_commands((REPO / doc).read_text())
    assert cmds
    for argv in cmds:
        _check(argv)


def test_flag_table_matches_parser():
    text = (REPO / "docs" / "cluster.md").read_text()
    documented = set(re.findall(r"^\| `(--[a-z-]+)", text, flags=re.M))
    assert documented == set(generate.FLAGS)


def test_configs_are_valid():
    for path in sorted((REPO / "configs").glob("*.yaml")):
        load_job_config(str(path))
