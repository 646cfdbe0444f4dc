"""docker/Dockerfile and docker/compose.yaml: structure (no Docker engine runs here)."""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from api.settings import Settings

DOCKER_DIR = Path(__file__).resolve().parents[2] / "docker"
REPO = DOCKER_DIR.parent


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((DOCKER_DIR / "compose.yaml").read_text())


@pytest.fixture(scope="module")
def dockerfile() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) pairs, continuation lines joined, comments dropped."""
    text = re.sub(r"\\\n", " ", (DOCKER_DIR / "Dockerfile").read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def _command(service: dict) -> list[str]:
    cmd = service.get("command", [])
    return shlex.split(cmd) if isinstance(cmd, str) else list(cmd)


def test_compose_services(compose):
    services = compose["services"]
    assert {"api", "scheduler", "postgres"} <= set(services)
    workers = [n for n, s in services.items() if _command(s)[:2] == ["dask", "worker"]]
    assert len(workers) == 2
    sched_cmd = _command(services["scheduler"])
    assert sched_cmd[:2] == ["dask", "scheduler"]
    port = sched_cmd[sched_cmd.index("--port") + 1]
    address = f"tcp://scheduler:{port}"
    for w in workers:
        assert _command(services[w])[2] == address
        assert "scheduler" in services[w]["depends_on"]
    # The API is pointed at that same scheduler, through the env name Settings reads.
    env = services["api"]["environment"]
    assert env["OMNIPLAN_DASK_ADDRESS"] == address
    assert "dask_address" in Settings.model_fields
    assert "api" not in services["api"].get("profiles", [])


def test_postgres_is_optional_profile(compose):
    services = compose["services"]
    assert services["postgres"]["profiles"] == ["postgres"]
    others = [n for n, s in services.items() if n != "postgres"]
    assert all("profiles" not in services[n] for n in others)
    assert "postgres" not in services["api"].get("depends_on", {})
    assert "OMNIPLAN_DATABASE_URL" in services["api"]["environment"]
    assert "pg_isready" in " ".join(services["postgres"]["healthcheck"]["test"])


def test_api_healthcheck_and_non_root(compose):
    api = compose["services"]["api"]
    test = " ".join(api["healthcheck"]["test"])
    assert "/livez" in test and "8000" in test
    assert api["ports"] == ["8000:8000"]
    assert api["build"]["dockerfile"] == "docker/Dockerfile"
    assert (DOCKER_DIR / api["build"]["context"] / api["build"]["dockerfile"]).is_file()
    for name, service in compose["services"].items():
        if name != "postgres":
            user = str(service.get("user", ""))
            assert user and user.split(":")[0] not in ("0", "root"), name
            # Same image, buildable by each service: nothing pulls a local image from a registry.
            assert service["image"] == api["image"] and service["build"] == api["build"], name


def test_dockerfile_slim_non_root_healthcheck(dockerfile):
    kinds = [k for k, _ in dockerfile]
    base = dict(dockerfile)["FROM"]
    assert re.fullmatch(r"python:3\.1[1-9][\w.\-]*-slim[\w.\-]*", base)
    users = [i for i, k in enumerate(kinds) if k == "USER"]
    assert users, "the image must switch to a non-root user"
    user = dockerfile[users[-1]][1].split(":")[0]
    assert user not in ("root", "0")
    # Nothing runs as root after the switch, and the server starts after it.
    assert all(k != "RUN" for k in kinds[users[-1] :])
    health = dict(dockerfile)["HEALTHCHECK"]
    assert "/livez" in health
    cmd = dict(dockerfile)["CMD"]
    assert '"serve"' in cmd and '"0.0.0.0"' in cmd
    assert dict(dockerfile)["EXPOSE"] == "8000"


def test_dockerfile_copies_existing_paths(dockerfile):
    for kind, args in dockerfile:
        if kind == "COPY":
            *sources, _dest = args.split()
            for src in sources:
                assert (REPO / src).exists(), src


def test_docker_compose_config_when_available():
    docker = shutil.which("docker")
    if docker is None:
        pytest.skip("no docker CLI on this machine")
    probe = subprocess.run([docker, "compose", "version"], capture_output=True, timeout=30)
    if probe.returncode != 0:
        pytest.skip("docker compose plugin not available")
    result = subprocess.run(
        [docker, "compose", "-f", str(DOCKER_DIR / "compose.yaml"), "config", "--quiet"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr


def test_compose_against_the_compose_spec():
    # An independent parser of the Compose Specification (typed: unknown keys, bad durations
    # or conditions are refused). Merge keys are resolved by YAML first, as docker compose does.
    compose_spec = pytest.importorskip("compose_spec")
    import json

    merged = yaml.safe_load((DOCKER_DIR / "compose.yaml").read_text())
    spec = {k: v for k, v in merged.items() if not k.startswith("x-")}
    parsed = compose_spec.PyCompose.from_json(json.dumps(spec))
    assert len(parsed) == len(merged["services"])
    broken = json.loads(json.dumps(spec))
    broken["services"]["api"]["healthcheck"]["interval"] = "soon"
    with pytest.raises(ValueError):
        compose_spec.PyCompose.from_json(json.dumps(broken))


def _instruction_index(dockerfile, kind: str, needle: str) -> int:
    hits = [i for i, (k, args) in enumerate(dockerfile) if k == kind and needle in args]
    assert hits, f"no {kind} with {needle!r}"
    return hits[0]


def test_dependencies_install_before_the_source_is_copied(dockerfile):
    # the layer that installs the dependencies sees only the metadata and the lock
    dep_install = _instruction_index(dockerfile, "RUN", "-c requirements.lock")
    first_source = min(
        i
        for i, (k, args) in enumerate(dockerfile)
        if k == "COPY" and any(p in args.split()[:-1] for p in ("dynamics", "planner", "api", "."))
    )
    assert dep_install < first_source
    meta = _instruction_index(dockerfile, "COPY", "pyproject.toml")
    assert "requirements.lock" in dockerfile[meta][1].split() and meta < dep_install
    # the package itself then installs without re-resolving the dependencies
    pkg = _instruction_index(dockerfile, "RUN", "--no-deps")
    assert pkg > first_source


def test_image_warms_up_at_build(dockerfile):
    warm = _instruction_index(dockerfile, "RUN", "omniplan warmup")
    assert warm > _instruction_index(dockerfile, "RUN", "--no-deps")
    cache = dict((k, a) for k, a in dockerfile if k == "ENV")["ENV"]
    assert "NUMBA_CACHE_DIR=/opt/numba-cache" in cache
    # the service user (switched to later) can read the compiled cache
    assert "/opt/numba-cache" in dockerfile[warm][1]
    assert warm < max(i for i, (k, _) in enumerate(dockerfile) if k == "USER")


def test_dockerignore_keeps_the_context_to_what_the_image_installs(dockerfile):
    import fnmatch

    rules = [
        line.strip()
        for line in (REPO / ".dockerignore").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    ]

    def ignored(path: str) -> bool:
        # Docker's rule: the last matching pattern wins; "!" re-includes.
        out = False
        for rule in rules:
            neg = rule.startswith("!")
            pat = rule[1:] if neg else rule
            pat = pat.rstrip("/")
            parts = path.split("/")
            prefixes = ["/".join(parts[: i + 1]) for i in range(len(parts))]
            if any(fnmatch.fnmatch(p, pat) for p in prefixes) or fnmatch.fnmatch(path, pat):
                out = not neg
        return out

    for kind, args in dockerfile:
        if kind == "COPY":
            for src in args.split()[:-1]:
                assert not ignored(src), f"{src} is copied but ignored"
    for path in (".git/config", "tests/conftest.py", "bench/run_all.py", "docs/operations.md"):
        assert ignored(path), path
    assert ignored("api/__pycache__/app.cpython-311.pyc")
    assert not ignored("api/app.py")


def test_dask_dashboard_is_not_published_by_default(compose):
    scheduler = compose["services"]["scheduler"]
    published = [str(p) for p in scheduler.get("ports", [])]
    assert not any("8787" in p for p in published)
    for name, service in compose["services"].items():
        assert not any("8787" in str(p) for p in service.get("ports", [])), name
    override = yaml.safe_load((DOCKER_DIR / "compose.dashboard.yaml").read_text())
    # the opt-in override binds it to the host's loopback interface only
    assert override["services"]["scheduler"]["ports"] == ["127.0.0.1:8787:8787"]
