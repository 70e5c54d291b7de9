"""What can be checked of docker/ without a Docker engine: every command the compose file
runs parses with our command lines, every file it names exists, the Dockerfile copies
what the package needs, and the router config is a router on the port the clients use."""
import re
import shlex
from pathlib import Path

import pytest
import yaml

from mfrl.learner.campaign.cli import build_parser as learner_parser
from mfrl.learner.campaign.config import load_config
from mfrl.services.cli import build_parser as sim_parser

DOCKER = Path(__file__).resolve().parent.parent / "docker"
REPO = DOCKER.parent


@pytest.fixture(scope="module")
def compose():
    return yaml.safe_load((DOCKER / "compose.yaml").read_text())


def test_compose_commands_parse_and_name_existing_files(compose):
    services = compose["services"]
    assert {"router", "sim-low", "sim-high", "learner"} <= set(services)
    ours = {name: s for name, s in services.items() if s.get("image", "") == "${MFRL_IMAGE:-mfrl-falsify:latest}"}
    assert len(ours) == 3
    for name, service in ours.items():
        prog, *args = service["command"]
        parser = {"mfrl-sim": sim_parser, "mfrl-learner": learner_parser}[prog]()
        ns = parser.parse_args(args)
        assert ns.connect == ["tcp/router:7447"] and ns.mode == "client", name
        if prog == "mfrl-learner":
            cfg = load_config(REPO / ns.config)
            assert {f.remote.fidelity for f in cfg.fidelities} == {"low", "high"}
            # two trajectories in flight, one per sim-high replica; the smoke test's in-process
            # comparison runs with the same workers
            assert ns.workers == services["sim-high"]["deploy"]["replicas"] == 2
            assert "--workers 2 --json /results/local.json" in (DOCKER / "smoke-test.sh").read_text()
        assert service["build"]["dockerfile"] == "docker/Dockerfile"


def test_router_config_listens_where_clients_connect(compose):
    text = (DOCKER / "zenoh-router.json5").read_text()
    assert re.search(r'mode:\s*"router"', text) and "tcp/0.0.0.0:7447" in text
    router = compose["services"]["router"]
    assert router["image"].startswith("eclipse/zenoh:")
    assert any(v.startswith("./zenoh-router.json5:") for v in router["volumes"])


def test_dockerfile_copies_every_package_folder():
    lines = [shlex.split(line) for line in (DOCKER / "Dockerfile").read_text().splitlines()
             if line.startswith("COPY ")]
    copied = {src for parts in lines for src in parts[1:-1] if not src.startswith("--")}
    assert {"pyproject.toml", "README.md", "protocol", "services", "learner", "examples"} <= copied
    for src in copied:
        assert (REPO / src).exists(), src


def test_the_high_fidelity_is_scaled_and_every_replica_is_its_own_instance(compose):
    high = compose["services"]["sim-high"]
    assert high["deploy"]["replicas"] == 2
    assert "--instance" not in high["command"]  # each replica: HOST-PID, the container's own host name


def test_the_local_router_override_runs_our_router_from_the_project_image(compose):
    override = yaml.safe_load((DOCKER / "compose.router-local.yaml").read_text())["services"]["router"]
    assert override["image"] == compose["services"]["sim-low"]["image"]
    prog, *args = override["command"]
    ns = sim_parser().parse_args(args)
    assert prog == "mfrl-sim" and ns.command == "router" and ns.listen == ["tcp/0.0.0.0:7447"]


def test_the_dockerfile_takes_its_base_image_as_a_build_argument():
    lines = [line for line in (DOCKER / "Dockerfile").read_text().splitlines() if line and not line.startswith("#")]
    assert lines[0].startswith("ARG BASE_IMAGE=") and lines[1] == "FROM ${BASE_IMAGE}"


def test_the_smoke_test_exits_77_without_a_docker_engine(tmp_path):
    import os
    import shutil
    import subprocess

    bin_ = tmp_path / "bin"
    bin_.mkdir()
    for tool in ("bash", "dirname", "mktemp", "date", "rm", "id", "seq", "sleep"):
        os.symlink(shutil.which(tool), bin_ / tool)
    p = subprocess.run([str(bin_ / "bash"), str(DOCKER / "smoke-test.sh")], capture_output=True, text=True,
                       env={"PATH": str(bin_)}, timeout=60)
    assert p.returncode == 77 and "no docker command" in p.stderr, p.stderr


def test_every_container_holds_the_deployments_secret_and_the_router_demands_it(compose):
    for name, service in compose["services"].items():
        assert any(v.endswith(":/run/mfrl/secret:ro") for v in service["volumes"]), name
        assert service["environment"]["MFRL_SECRET_FILE"] == "/run/mfrl/secret", name
    text = (DOCKER / "zenoh-router.json5").read_text()
    assert re.search(r'usrpwd:\s*\{\s*dictionary_file:\s*"/run/mfrl/secret"', text)


def test_the_smoke_test_needs_no_python_of_the_host_and_undoes_what_dockerd_did():
    script = (DOCKER / "smoke-test.sh").read_text()
    code = "\n".join(line for line in script.replace("\\\n", " ").splitlines() if not line.lstrip().startswith("#"))
    assert ".venv" not in code and "PYTHON" not in code
    host_python = [line for line in code.splitlines() if re.match(r"\s*(\S*/)?python3?\s", line)]
    assert host_python == [], host_python  # python runs only in the image (a `docker run ... python` line)
    assert 'docker run --rm --network none' in code and "mfrl-learner run examples/gridworld-mf.toml" in code
    assert "save_network" in code and "iptables-restore" not in code.split("save_network()")[0]
    assert 'ip link delete docker0' in code and '"$tool-restore"' in code


def test_the_smoke_tests_comparison_reads_what_a_result_holds(tmp_path):
    """The comparison the smoke test runs in its image, run here on a real result: a key the
    result format dropped would fail only after a whole Docker deployment otherwise."""
    import json
    import subprocess
    import sys

    script = (DOCKER / "smoke-test.sh").read_text()
    compare = script.split("<<'EOF'\n", 1)[1].split("\nEOF\n", 1)[0]
    local, remote = tmp_path / "local.json", tmp_path / "remote.json"
    subprocess.run([sys.executable, "-m", "mfrl.learner", "run", str(REPO / "examples" / "gridworld-mf.toml"),
                    "--quiet", "--no-auth", "--json", str(local)], check=True, capture_output=True, timeout=120)
    result = json.loads(local.read_text())

    def run(doc: dict) -> subprocess.CompletedProcess:
        remote.write_text(json.dumps(doc))
        return subprocess.run([sys.executable, "-", str(remote), str(local)], input=compare, capture_output=True,
                              text=True, timeout=60)

    same = run(result)
    assert same.returncode == 0 and "the Docker result equals the in-process run (1000 iterations" in same.stdout, same
    assert f"{len(result['failures'])} confirmed failures" in same.stdout
    other = run({**result, "samples": {**result["samples"], "high": result["samples"]["high"] + 1}})
    assert other.returncode == 1 and "differs from the in-process run in ['samples']" in other.stderr, other
    lacking = run({k: v for k, v in result.items() if k != "scenarios"})
    assert lacking.returncode == 1 and "the results lack ['scenarios']" in lacking.stderr, lacking
