"""What the tests know about ops/k8s/: the two variants (base, router) as lists of resources with
the overlay's patches applied, each pod's `pickfleet` command line as the pod would run it, and
the real binary's command-line and configuration surface (`pickfleet … --help`, `pickfleet
config`). No cluster and no network: kustomize is modelled for what these manifests use (and
the model is compared with the real one where kubectl or kustomize is on PATH)."""

from __future__ import annotations

import copy
import json
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import yaml
from rust_bins import rust_binary

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[3]
K8S = REPO / "ops" / "k8s"
DOCKERFILE = REPO / "ops" / "docker" / "Dockerfile"
VARIANTS = ("base", "router")


# --- the real binary -------------------------------------------------------------------------

def binary() -> Path:
    return rust_binary("pickfleet")


def pickfleet(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    out = subprocess.run([str(binary()), *args], capture_output=True, text=True, cwd=REPO,
                         timeout=60)
    if check:
        assert out.returncode == 0, f"pickfleet {' '.join(args)}: {out.stderr}"
    return out


@dataclass
class Cli:
    """One (sub)command's surface from its --help: subcommands, options (name -> takes a value),
    the possible values of options that list them, and whether it takes positionals."""
    subcommands: set[str] = field(default_factory=set)
    options: dict[str, bool] = field(default_factory=dict)
    choices: dict[str, set[str]] = field(default_factory=dict)
    positionals: bool = False


@lru_cache(maxsize=None)
def cli(*path: str) -> Cli:
    text = pickfleet(*path, "--help").stdout
    c = Cli()
    section = None
    current = None
    in_possible = False
    for line in text.splitlines():
        if re.match(r"^[A-Z][A-Za-z ]*:$", line):
            section = line[:-1]
            current = None
            continue
        if section == "Commands":
            m = re.match(r"^  ([a-z][a-z0-9-]*)\s", line + " ")
            if m and m.group(1) != "help":
                c.subcommands.add(m.group(1))
        elif section == "Arguments":
            if line.strip().startswith("<"):
                c.positionals = True
        elif section == "Options":
            m = re.match(r"^\s+(?:-\w, )?--([a-z0-9-]+)( <[^>]+>)?", line)
            if m:
                current = m.group(1)
                c.options[current] = bool(m.group(2))
                in_possible = False
                inline = re.search(r"\[possible values: ([^\]]+)\]", line)
                if inline:
                    c.choices[current] = {v.strip() for v in inline.group(1).split(",")}
                continue
            if current is None:
                continue
            inline = re.search(r"\[possible values: ([^\]]+)\]", line)
            if inline:
                c.choices[current] = {v.strip() for v in inline.group(1).split(",")}
            if line.strip() == "Possible values:":
                in_possible = True
                c.choices[current] = set()
            elif in_possible:
                m = re.match(r"^\s+- ([A-Za-z0-9_-]+):", line)
                if m:
                    c.choices[current].add(m.group(1))
                elif line.strip():
                    in_possible = False
    return c


def flatten(table: dict, prefix: str = "") -> dict[str, object]:
    keys = {}
    for k, v in table.items():
        if isinstance(v, dict):
            keys.update(flatten(v, f"{prefix}{k}."))
        else:
            keys[f"{prefix}{k}"] = v
    return keys


@lru_cache(maxsize=None)
def config_keys() -> frozenset[str]:
    """Every key of the effective configuration (`pickfleet config`, TOML)."""
    return frozenset(flatten(tomllib.loads(pickfleet("config").stdout)))


# --- the manifests ---------------------------------------------------------------------------

def load_yaml_docs(path: Path) -> list[dict]:
    return [d for d in yaml.safe_load_all(path.read_text()) if d is not None]


def kustomization(variant: str) -> dict:
    return yaml.safe_load((K8S / variant / "kustomization.yaml").read_text())


def manifest_files() -> list[Path]:
    """Every YAML file under ops/k8s but the kustomizations."""
    return sorted(p for p in K8S.rglob("*.yaml")
                  if p.name != "kustomization.yaml" and "tests" not in p.parts)


def generated_secrets(variant: str) -> dict[str, dict[str, Path]]:
    """secretGenerator name -> {key: source file}, the base's and the variant's."""
    secrets = {}
    for v in ({"base", variant}):
        for gen in kustomization(v).get("secretGenerator", []):
            secrets[gen["name"]] = {Path(f).name: K8S / v / f for f in gen["files"]}
    return secrets


def generated_configmaps(variant: str) -> dict[str, dict[str, str]]:
    maps = {}
    for v in ({"base", variant}):
        for gen in kustomization(v).get("configMapGenerator", []):
            maps[gen["name"]] = {Path(f).name: (K8S / v / f).read_text() for f in gen["files"]}
    return maps


def merge_patch(target: dict, patch: dict) -> None:
    """A strategic merge patch as far as these overlays use it: maps merge, the `containers`
    list merges by name, any other list or scalar replaces."""
    for k, v in patch.items():
        if k == "containers":
            by_name = {c["name"]: c for c in target.setdefault(k, [])}
            for c in v:
                assert c["name"] in by_name, f"the patch names a container that is not there: {c['name']}"
                merge_patch(by_name[c["name"]], c)
        elif isinstance(v, dict) and isinstance(target.get(k), dict):
            merge_patch(target[k], v)
        else:
            target[k] = copy.deepcopy(v)


@lru_cache(maxsize=None)
def _resources(variant: str) -> tuple:
    k = kustomization(variant)
    out = []
    for entry in k.get("resources", []):
        path = K8S / variant / entry
        if path.is_dir():
            out.extend(copy.deepcopy(list(_resources(path.name))))
        else:
            out.extend(load_yaml_docs(path))
    for p in k.get("patches", []):
        for patch in load_yaml_docs(K8S / variant / p["path"]):
            target = [r for r in out if r["kind"] == patch["kind"]
                      and r["metadata"]["name"] == patch["metadata"]["name"]]
            assert len(target) == 1, f"{p['path']} matches {len(target)} resources"
            merge_patch(target[0], {k2: v for k2, v in patch.items() if k2 not in ("apiVersion", "kind", "metadata")})
    return tuple(out)


def resources(variant: str) -> list[dict]:
    return copy.deepcopy(list(_resources(variant)))


def find(res: list[dict], kind: str, name: str) -> dict:
    hits = [r for r in res if r["kind"] == kind and r["metadata"]["name"] == name]
    assert len(hits) == 1, f"{kind}/{name}: {len(hits)} found"
    return hits[0]


def workloads(res: list[dict]) -> list[dict]:
    return [r for r in res if r["kind"] in ("StatefulSet", "Deployment")]


def dockerfile_image() -> str:
    m = re.search(r"^#\s+image:\s+(\S+)$", DOCKERFILE.read_text(), re.M)
    assert m, "ops/docker/Dockerfile documents no `# image: NAME`"
    return m.group(1)


def is_pickfleet(container: dict) -> bool:
    return container["image"].split(":")[0] == dockerfile_image().split(":")[0]


# --- a pod's command line --------------------------------------------------------------------

def pod_env(workload: dict, container: dict, ordinal: int) -> dict[str, str]:
    env = {}
    for e in container.get("env", []):
        if "value" in e:
            env[e["name"]] = str(e["value"])
            continue
        ref = e["valueFrom"]["fieldRef"]["fieldPath"]
        if ref == "metadata.labels['apps.kubernetes.io/pod-index']":
            assert workload["kind"] == "StatefulSet", "only StatefulSet pods have an index label"
            env[e["name"]] = str(ordinal)
        elif ref == "metadata.name":
            env[e["name"]] = f"{workload['metadata']['name']}-{ordinal}"
        else:
            raise AssertionError(f"the tests do not model fieldRef {ref}")
    return env


def k8s_expand(s: str, env: dict[str, str]) -> str:
    """Kubernetes' $(VAR) expansion in command and args ($$ escapes)."""
    return re.sub(r"\$\$|\$\(([A-Za-z_][A-Za-z0-9_]*)\)",
                  lambda m: "$" if m.group(0) == "$$" else env.get(m.group(1), m.group(0)), s)


def pickfleet_argvs(workload: dict, container: dict, ordinal: int, stub_dir: Path) -> list[list[str]]:
    """The arguments `pickfleet` gets in this pod: the container's command and args run for real,
    through /bin/sh when the command is a shell, with a stub `pickfleet` on PATH that records
    them."""
    env = pod_env(workload, container, ordinal)
    argv = [k8s_expand(a, env) for a in container.get("command", []) + container.get("args", [])]
    assert argv, f"{container['name']}: no command (the image's entrypoint is not modelled)"
    record = stub_dir / f"argv-{os.getpid()}-{workload['metadata']['name']}-{ordinal}.jsonl"
    record.unlink(missing_ok=True)
    stub = stub_dir / "pickfleet"
    if not stub.exists():
        stub.write_text(f"#!{sys.executable}\nimport json, os, sys\n"
                        "with open(os.environ['PICKFLEET_ARGV_RECORD'], 'a') as f:\n"
                        "    f.write(json.dumps(sys.argv[1:]) + '\\n')\n")
        stub.chmod(0o755)
    if argv[0] in ("/bin/sh", "sh", "/bin/bash", "bash"):
        argv[0] = "/bin/sh"
    elif argv[0] in ("pickfleet", "/usr/local/bin/pickfleet"):
        argv[0] = str(stub)
    else:
        raise AssertionError(f"{container['name']}: command {argv[0]} is neither pickfleet nor a shell")
    run_env = {**env, "PATH": f"{stub_dir}:/usr/bin:/bin", "PICKFLEET_ARGV_RECORD": str(record)}
    out = subprocess.run(argv, env=run_env, capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, f"{container['name']}: the command failed: {out.stderr}"
    assert record.exists(), f"{container['name']}: the command never runs pickfleet"
    return [json.loads(line) for line in record.read_text().splitlines()]


@dataclass
class Invocation:
    subcommand: list[str]
    flags: list[tuple[str, str | None]]  # (name, value), in order

    def values(self, name: str) -> list[str]:
        return [v for n, v in self.flags if n == name]

    def value(self, name: str, default=None):
        vals = self.values(name)
        return vals[-1] if vals else default


def parse(argv: list[str]) -> Invocation:
    """Splits `pickfleet` arguments into the subcommand path and its flags, checking each against
    the real binary's --help: an unknown subcommand or flag, a flag missing its value and a
    value outside the listed possible values all fail."""
    path: list[str] = []
    i = 0
    while i < len(argv) and not argv[i].startswith("-") and argv[i] in cli(*path).subcommands:
        path.append(argv[i])
        i += 1
    assert path, f"`pickfleet {argv[0] if argv else ''}`: no such subcommand ({sorted(cli().subcommands)})"
    here = cli(*path)
    assert not here.subcommands, f"`pickfleet {' '.join(path)}` needs a subcommand: {argv}"
    flags = []
    while i < len(argv):
        token = argv[i]
        assert token.startswith("--"), (
            f"`pickfleet {' '.join(path)}`: unexpected argument {token!r}" if not here.positionals
            else f"positionals are not modelled: {token!r}")
        name, eq, inline = token[2:].partition("=")
        assert name in here.options, (
            f"`pickfleet {' '.join(path)}` has no flag --{name} (it has {sorted(here.options)})")
        if here.options[name]:
            if eq:
                value = inline
            else:
                i += 1
                assert i < len(argv), f"--{name} needs a value"
                value = argv[i]
            if name in here.choices:
                assert value in here.choices[name], f"--{name} {value}: not one of {sorted(here.choices[name])}"
        else:
            assert not eq, f"--{name} takes no value"
            value = None
        flags.append((name, value))
        i += 1
    return Invocation(path, flags)


def mounted(container: dict, pod_spec: dict, path: str) -> tuple[dict, str]:
    """The volume a path in the container lies on, and the path below the mount."""
    best = None
    for m in container.get("volumeMounts", []):
        root = m["mountPath"].rstrip("/") + "/"
        if path.startswith(root) and (best is None or len(root) > len(best[0])):
            best = (root, m)
    assert best, f"{path} is on no volume of container {container['name']}"
    root, m = best
    volumes = {v["name"]: v for v in pod_spec.get("volumes", [])}
    if m["name"] in volumes:
        return volumes[m["name"]], path[len(root):]
    return {"name": m["name"], "volumeClaimTemplate": True}, path[len(root):]


def process_names(inv: Invocation) -> list[str]:
    """The names of the processes an invocation starts ({name} in the TLS paths)."""
    sub = inv.subcommand[0]
    if sub == "launch":
        role = inv.value("role", "all")
        if role == "learner":
            return ["learner"]
        assert role == "actors", "a pod runs one host's part of a fleet: --role learner or actors"
        first = int(inv.value("first-id", "0"))
        return [f"actor-{first + i}" for i in range(int(inv.value("actors")))]
    if sub == "learner":
        return ["learner"]
    if sub in ("actor", "evaluator"):
        return [f"{sub}-{int(inv.value('id'))}"]
    raise AssertionError(f"`pickfleet {sub}` is not a fleet process")


def config_args(inv: Invocation, resolve_file) -> list[str]:
    """`pickfleet config` arguments giving the invocation's effective configuration: --config
    (a file in the pod, read from its ConfigMap), every --set in order, and what launch's
    --connect and --transport set."""
    args = []
    for name, value in inv.flags:
        if name == "config":
            args += ["--config", str(resolve_file(value))]
        elif name == "set":
            args += ["--set", value]
        elif name == "transport":
            args += ["--set", f"transport.backend={value}"]
    connect = inv.values("connect")
    if connect:
        args += ["--set", "transport.zenoh.connect=" + json.dumps(connect)]
    return args


def endpoint(ep: str) -> tuple[str, str, int]:
    m = re.fullmatch(r"(tcp|tls)/(.+):(\d+)", ep)
    assert m, f"not a zenoh endpoint: {ep}"
    return m.group(1), m.group(2), int(m.group(3))


# --- the real kustomize, where there is one -----------------------------------------------------

def kustomize_command() -> list[str] | None:
    """`kubectl kustomize` (kubectl bundles kustomize) or `kustomize build`, if on PATH."""
    if shutil.which("kubectl"):
        return ["kubectl", "kustomize"]
    if shutil.which("kustomize"):
        return ["kustomize", "build"]
    return None


def kustomize_build(root: Path, variant: str) -> list[dict]:
    """What `kubectl apply -k ROOT/VARIANT` would send, rendered offline (no cluster)."""
    cmd = kustomize_command()
    assert cmd, "no kubectl or kustomize on PATH"
    out = subprocess.run([*cmd, str(root / variant)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, f"{' '.join(cmd)} {variant}: {out.stderr}"
    return [d for d in yaml.safe_load_all(out.stdout) if d is not None]


def unhash_generated_names(rendered: list[dict]) -> tuple[list[dict], dict[str, str]]:
    """The rendered resources with the hash suffix kustomize gives generated ConfigMaps and
    Secrets taken off their names and off every reference to them; and that renaming."""
    generators = {g["name"] for v in VARIANTS
                  for section in ("configMapGenerator", "secretGenerator")
                  for g in kustomization(v).get(section, [])}
    renames = {}
    for r in rendered:
        name = r["metadata"]["name"]
        if r["kind"] in ("ConfigMap", "Secret"):
            m = re.fullmatch(r"(.+)-[a-z0-9]{10}", name)
            if m and m.group(1) in generators:
                renames[name] = m.group(1)

    def walk(node):
        if isinstance(node, dict):
            return {k: walk(v) for k, v in node.items()}
        if isinstance(node, list):
            return [walk(v) for v in node]
        return renames.get(node, node) if isinstance(node, str) else node

    return [walk(r) for r in rendered], renames


def strip_comments(text: str) -> str:
    return "".join(line + "\n" for line in text.splitlines() if not line.startswith("//"))


# --- init containers -----------------------------------------------------------------------------

def init_container_files(variant: str, workload: dict, ordinal: int, work: Path) -> dict[str, dict[str, str]]:
    """What the pod's init containers leave in its emptyDir volumes, run for real through
    /bin/sh with every mount path of theirs moved under `work`: {volume: {file: origin}}, the
    origin of a file copied from a Secret or ConfigMap being `NAME/KEY` (each such volume is
    filled with one file per key holding that text)."""
    spec = workload["spec"]["template"]["spec"]
    volumes = {v["name"]: v for v in spec.get("volumes", [])}
    secrets = generated_secrets(variant)
    maps = generated_configmaps(variant)
    root = work / f"{variant}-{workload['metadata']['name']}-{ordinal}"
    if root.exists():
        shutil.rmtree(root)
    for name, vol in volumes.items():
        (root / name).mkdir(parents=True)
        source = vol.get("secret", {}).get("secretName") or vol.get("configMap", {}).get("name")
        keys = secrets.get(source) or maps.get(source) or {}
        for key in keys:
            (root / name / key).write_text(f"{source}/{key}")
    for c in spec.get("initContainers", []):
        env = pod_env(workload, c, ordinal)
        argv = [k8s_expand(a, env) for a in c.get("command", []) + c.get("args", [])]
        assert argv and argv[0] in ("/bin/sh", "sh"), f"{c['name']}: only shell init containers are modelled"
        mounts = sorted(c.get("volumeMounts", []), key=lambda m: -len(m["mountPath"]))
        for m in mounts:
            assert m["name"] in volumes, f"{c['name']} mounts {m['name']}, which the pod lacks"
            argv = [a.replace(m["mountPath"], str(root / m["name"])) for a in argv]
        out = subprocess.run(["/bin/sh", *argv[1:]], env={**env, "PATH": "/usr/bin:/bin"},
                             capture_output=True, text=True, timeout=30)
        assert out.returncode == 0, f"{c['name']}: {out.stderr}"
    return {name: {f.name: f.read_text() for f in sorted((root / name).iterdir())}
            for name, vol in volumes.items() if "emptyDir" in vol}


# --- network policies ------------------------------------------------------------------------------

def selector_matches(selector: dict, labels: dict[str, str]) -> bool:
    """A Kubernetes label selector (matchLabels, matchExpressions) against `labels`."""
    if not selector.get("matchLabels", {}).items() <= labels.items():
        return False
    for e in selector.get("matchExpressions", []):
        key, op, values = e["key"], e["operator"], e.get("values", [])
        ok = {"In": labels.get(key) in values,
              "NotIn": key not in labels or labels[key] not in values,
              "Exists": key in labels,
              "DoesNotExist": key not in labels}[op]
        if not ok:
            return False
    return True


@dataclass(frozen=True)
class Peer:
    """A pod that opens a connection: its namespace's labels and its own."""
    namespace: str
    labels: tuple[tuple[str, str], ...]

    def namespace_labels(self) -> dict[str, str]:
        return {"kubernetes.io/metadata.name": self.namespace}


def network_admits(variant: str, workload: dict, port: dict, peer: Peer) -> bool:
    """Whether the variant's NetworkPolicies let `peer` connect to container port `port` (its
    name and number) of the workload's pods, as Kubernetes defines it: a pod no policy selects
    for Ingress takes anything; a selected one takes what any rule of any of them admits."""
    namespace = kustomization(variant)["namespace"]
    labels = workload["spec"]["template"]["metadata"]["labels"]
    policies = [r for r in resources(variant) if r["kind"] == "NetworkPolicy"
                and "Ingress" in r["spec"].get("policyTypes", ["Ingress"])
                and selector_matches(r["spec"]["podSelector"], labels)]
    if not policies:
        return True
    peer_labels = dict(peer.labels)
    for policy in policies:
        for rule in policy["spec"].get("ingress", []):
            ports = rule.get("ports")
            if ports is not None and not any(
                    p.get("protocol", "TCP") == "TCP" and p.get("port") in (None, port.get("name"), port["containerPort"])
                    for p in ports):
                continue
            sources = rule.get("from")
            if sources is None:
                return True
            for s in sources:
                assert "ipBlock" not in s, "ipBlock peers are not modelled"
                in_namespace = (selector_matches(s["namespaceSelector"], peer.namespace_labels())
                                if "namespaceSelector" in s else peer.namespace == namespace)
                if in_namespace and selector_matches(s.get("podSelector", {}), peer_labels):
                    return True
    return False
