"""ops/k8s/ and ops/docker/Dockerfile, offline (docs/cluster.md): the manifests against
Kubernetes' schemas (kubernetes-validate, pinned) and, where kubectl is on PATH, as the real
kustomize renders them; every pickfleet command line in them against the real binary
(subcommands, flags, --set keys, the effective config); the cross-references (Secrets and the
TLS paths, file modes, ports, Services and endpoints, certificates and the hosts dialled, the
Prometheus jobs); and the image's Dockerfile against the repository."""

from __future__ import annotations

import fnmatch
import json
import os
import re
import shutil
import socket
import subprocess
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import kubernetes_validate
import pytest
import yaml

from k8s_model import (DOCKERFILE, K8S, REPO, VARIANTS, Invocation, Peer, binary, config_args,
                       config_keys, dockerfile_image, endpoint, find, flatten, generated_configmaps,
                       generated_secrets, init_container_files, is_pickfleet, kustomization,
                       kustomize_build, kustomize_command, load_yaml_docs, manifest_files, mounted,
                       network_admits, parse, pickfleet, pickfleet_argvs, process_names, resources,
                       selector_matches, strip_comments, tomllib, unhash_generated_names, workloads)

# The Kubernetes version the manifests are validated against (the newest kubernetes-validate
# 1.34.1 bundles). The actor StatefulSet needs >= 1.28 (the pod-index label).
KUBERNETES_VERSION = "1.34.0"


# --- (a) the schemas -------------------------------------------------------------------------

def validate(resource: dict) -> None:
    try:
        kubernetes_validate.validate(resource, KUBERNETES_VERSION, strict=True)
    except kubernetes_validate.ValidationError as e:
        path = ".".join(str(p) for p in e.path)
        raise AssertionError(f"{resource['kind']}/{resource['metadata'].get('name')}: {path}: {e.message}")


PATCHES = {(v, p["path"]) for v in VARIANTS for p in kustomization(v).get("patches", [])}


@pytest.mark.parametrize("path", [p for p in manifest_files() if (p.parent.name, p.name) not in PATCHES],
                         ids=lambda p: str(p.relative_to(K8S)))
def test_every_manifest_validates_against_the_kubernetes_schema(path):
    # Patches are partial resources: they are validated merged into their targets (below).
    docs = load_yaml_docs(path)
    assert docs
    for doc in docs:
        validate(doc)


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_resource_of_each_variant_validates_with_the_patches_applied(variant):
    res = resources(variant)
    assert {r["kind"] for r in res} >= {"Namespace", "StatefulSet", "Deployment", "Service"}
    for r in res:
        validate(r)


def test_the_validation_needs_no_network_and_refuses_a_broken_manifest(monkeypatch):
    def no_network(*args, **kwargs):
        raise AssertionError("kubernetes-validate tried to open a socket")
    monkeypatch.setattr(socket, "socket", no_network)
    monkeypatch.setattr(socket, "create_connection", no_network)
    learner = find(resources("base"), "StatefulSet", "pickfleet-learner")
    validate(learner)
    for breakage in ("replicas", "field", "port"):
        broken = resources("base")
        bad = find(broken, "StatefulSet", "pickfleet-learner")
        container = bad["spec"]["template"]["spec"]["containers"][0]
        if breakage == "replicas":
            bad["spec"]["replicas"] = "one"
        elif breakage == "field":
            container["comand"] = ["pickfleet"]
        else:
            container["ports"][0]["containerPort"] = "zenoh"
        with pytest.raises(AssertionError):
            validate(bad)


@pytest.mark.parametrize("variant", VARIANTS)
def test_the_kustomization_names_every_file_and_only_files_that_exist(variant, made_certs):
    k = kustomization(variant)
    named = set()
    for entry in k.get("resources", []):
        assert (K8S / variant / entry).exists(), entry
        named.add((K8S / variant / entry).resolve())
    for p in k.get("patches", []):
        assert (K8S / variant / p["path"]).is_file(), p["path"]
        named.add((K8S / variant / p["path"]).resolve())
    mine = {p.resolve() for p in manifest_files() if p.parent.name == variant}
    assert mine <= named, f"not in {variant}/kustomization.yaml: {sorted(map(str, mine - named))}"
    for gen in k.get("configMapGenerator", []):
        for f in gen["files"]:
            assert (K8S / variant / f).is_file(), f
    for name, keys in generated_secrets(variant).items():
        for key, source in keys.items():
            assert source.parent.name == "certs", f"{name}: {source} is not a generated certificate"
            assert key in made_certs.files, f"{name}: make-certs.sh does not write {key}"


def modelled_output(variant: str) -> dict[tuple[str, str], dict]:
    """What the model says `kubectl apply -k` sends: the resources with the patches applied and
    the generated ConfigMaps and Secrets (a Secret by its keys), by (kind, name)."""
    out = {(r["kind"], r["metadata"]["name"]): r for r in resources(variant)}
    for name, data in generated_configmaps(variant).items():
        out[("ConfigMap", name)] = {"apiVersion": "v1", "kind": "ConfigMap",
                                    "metadata": {"name": name}, "data": data}
    for name, keys in generated_secrets(variant).items():
        out[("Secret", name)] = {"apiVersion": "v1", "kind": "Secret", "type": "Opaque",
                                 "metadata": {"name": name}, "data": sorted(keys)}
    return out


@pytest.mark.parametrize("variant", VARIANTS)
def test_real_kustomize_renders_what_the_model_says_and_it_validates(variant, made_certs, tmp_path):
    # Every other test reads the manifests through k8s_model's kustomize (resources, patches,
    # generators): here the real one (kubectl's) renders a copy holding make-certs.sh's files,
    # and must give the same resources, in the namespace, each valid against the schema.
    if kustomize_command() is None:
        pytest.skip("no kubectl or kustomize on PATH: the model is not cross-checked")
    root = tmp_path / "k8s"
    shutil.copytree(K8S, root, ignore=shutil.ignore_patterns("tests", "certs"))
    shutil.copytree(made_certs.dir, root / "base" / "certs")
    rendered, renames = unhash_generated_names(kustomize_build(root, variant))
    expected = modelled_output(variant)
    assert set(renames.values()) == {name for kind, name in expected if kind in ("ConfigMap", "Secret")}
    got = {}
    for r in rendered:
        validate(r)
        if r["kind"] != "Namespace":
            assert r["metadata"].pop("namespace") == kustomization(variant)["namespace"], r["metadata"]
        if r["kind"] == "Secret":
            r["data"] = sorted(r["data"])
        got[(r["kind"], r["metadata"]["name"])] = r
    assert sorted(got) == sorted(expected)
    for key, r in got.items():
        assert r == expected[key], f"{variant}: kustomize renders {key} otherwise than the model"


# --- (b) the command lines against the real binary -------------------------------------------

@dataclass
class Pod:
    variant: str
    workload: dict
    container: dict
    ordinal: int
    inv: Invocation
    config: dict

    @property
    def spec(self) -> dict:
        return self.workload["spec"]["template"]["spec"]

    @property
    def label(self) -> str:
        return f"{self.variant}:{self.workload['metadata']['name']}-{self.ordinal}"

    def port(self, name: str) -> int:
        ports = {p["name"]: p["containerPort"] for p in self.container.get("ports", [])}
        assert name in ports, f"{self.label}: no container port named {name}"
        return ports[name]


def file_in_pod(variant: str, container: dict, spec: dict, path: str) -> str:
    """The content of a file the container reads, from the ConfigMap mounted there."""
    volume, rel = mounted(container, spec, path)
    assert "configMap" in volume, f"{path} is not on a ConfigMap"
    name = volume["configMap"]["name"]
    maps = {r["metadata"]["name"]: r["data"] for r in resources(variant) if r["kind"] == "ConfigMap"}
    maps.update(generated_configmaps(variant))
    assert name in maps, f"no ConfigMap {name}"
    assert rel in maps[name], f"ConfigMap {name} has no key {rel} ({sorted(maps[name])})"
    return maps[name][rel]


@lru_cache(maxsize=None)
def pods(variant: str, stub_dir: Path, files_dir: Path) -> tuple[Pod, ...]:
    out = []
    for w in workloads(resources(variant)):
        spec = w["spec"]["template"]["spec"]
        for c in spec["containers"]:
            if not is_pickfleet(c):
                continue
            ordinal, last = 0, 0
            while ordinal <= last:
                argvs = pickfleet_argvs(w, c, ordinal, stub_dir)
                assert len(argvs) == 1, f"{c['name']}: runs pickfleet {len(argvs)} times"
                inv = parse(argvs[0])

                def resolve(path, c=c, spec=spec):
                    local = files_dir / f"{variant}-{Path(path).name}"
                    local.write_text(file_in_pod(variant, c, spec, path))
                    return local

                out_cfg = pickfleet("config", *config_args(inv, resolve), check=False)
                assert out_cfg.returncode == 0, (
                    f"{variant}:{w['metadata']['name']}-{ordinal}: pickfleet refuses the pod's "
                    f"configuration: {out_cfg.stderr}")
                config = tomllib.loads(out_cfg.stdout)
                out.append(Pod(variant, w, c, ordinal, inv, config))
                if w["kind"] == "StatefulSet" and ordinal == 0:
                    # Every ordinal scaling can reach: 0 .. transport.max_actors-1 for actors.
                    replicas = w["spec"].get("replicas", 1)
                    last = (config["transport"]["max_actors"] - 1
                            if inv.subcommand == ["launch"] and inv.value("role") == "actors"
                            else replicas - 1)
                ordinal += 1
    return tuple(out)


@pytest.fixture(scope="module")
def all_pods(tmp_path_factory):
    stub = tmp_path_factory.mktemp("stub")
    files = tmp_path_factory.mktemp("files")
    return {v: pods(v, stub, files) for v in VARIANTS}


def test_the_parser_knows_the_binarys_surface():
    assert {"launch", "learner", "actor", "evaluator", "config", "certs"} <= cli_subcommands()
    from k8s_model import cli
    launch = cli("launch")
    assert launch.options["role"] and not launch.options["resume"]
    assert launch.choices["role"] == {"all", "learner", "actors"}
    assert {"actors", "first-id", "connect", "config", "set"} <= set(launch.options)
    assert {"transport.zenoh.tls.certificate", "metrics.port", "checkpoint.dir"} <= config_keys()


def cli_subcommands():
    from k8s_model import cli
    return cli().subcommands


@pytest.mark.parametrize("argv, complaint", [
    (["launch", "--role", "learner", "--resum"], "no flag --resum"),
    (["launch", "--role", "leader"], "not one of"),
    (["lerner"], "no such subcommand"),
    (["actor", "--id"], "needs a value"),
    (["actor", "--id", "0", "extra"], "unexpected argument"),
    (["certs"], "needs a subcommand"),
])
def test_a_command_line_the_binary_does_not_have_is_refused(argv, complaint):
    with pytest.raises(AssertionError, match=complaint):
        parse(argv)


def test_every_pod_runs_a_pickfleet_command_the_binary_has(all_pods):
    seen = set()
    for variant, ps in all_pods.items():
        for p in ps:
            # parse() already checked the subcommand, each flag, its value and possible values.
            seen.add((variant, p.workload["metadata"]["name"], " ".join(p.inv.subcommand)))
            if p.inv.subcommand == ["launch"]:
                assert p.inv.value("role") in ("learner", "actors"), p.label
    for v in VARIANTS:
        assert (v, "pickfleet-learner", "launch") in seen
        assert (v, "pickfleet-actor", "launch") in seen
        assert (v, "pickfleet-evaluator", "evaluator") in seen


def test_every_set_key_and_config_file_key_exists_in_pickfleet_config(all_pods, tmp_path):
    keys = config_keys()
    files = set()
    for ps in all_pods.values():
        for p in ps:
            for value in p.inv.values("set"):
                key, eq, _ = value.partition("=")
                assert eq, f"{p.label}: --set {value} has no `=`"
                assert key in keys, f"{p.label}: --set {key}: not a key of `pickfleet config`"
            for path in p.inv.values("config"):
                files.add(file_in_pod(p.variant, p.container, p.spec, path))
    assert files
    for text in files:
        for key in flatten(tomllib.loads(text)):
            assert key in keys, f"the pods' config file names {key}: not a key of `pickfleet config`"


def test_the_effective_config_is_a_tls_fleet_over_zenoh_reachable_by_probes(all_pods):
    for ps in all_pods.values():
        for p in ps:
            t = p.config["transport"]
            assert t["backend"] == "zenoh", p.label
            tls = t["zenoh"]["tls"]
            assert tls["root_ca"] and tls["certificate"] and tls["private_key"], p.label
            assert tls["verify_name"] and tls["access_control"], p.label
            assert p.config["metrics"]["enabled"] and p.config["metrics"]["bind"] == "0.0.0.0", p.label
            assert p.config["metrics"]["port"] != 0, f"{p.label}: probes need a fixed port"


# --- (c) cross-references --------------------------------------------------------------------

def tls_files_seen(p: Pod, path: str, work: Path) -> tuple[str, dict[str, str]]:
    """The file the process reads at `path` as `SECRET/KEY`, and every file of the volume it lies
    on (the same form): straight from a Secret, or from an emptyDir an init container filled."""
    secrets = generated_secrets(p.variant)
    volume, key = mounted(p.container, p.spec, path)
    if "secret" in volume:
        secret = volume["secret"]["secretName"]
        assert secret in secrets, f"{p.label}: no generated Secret {secret}"
        files = {k: f"{secret}/{k}" for k in secrets[secret]}
    else:
        assert "emptyDir" in volume, f"{p.label}: {path} is neither on a Secret nor on an emptyDir"
        files = init_container_files(p.variant, p.workload, p.ordinal, work)[volume["name"]]
    assert key in files, f"{p.label}: no {key} on the volume of {path} ({sorted(files)})"
    return files[key], files


def test_the_tls_files_each_process_reads_are_keys_of_the_secret_mounted_there(all_pods, tmp_path):
    for ps in all_pods.values():
        for p in ps:
            secrets = generated_secrets(p.variant)
            tls = p.config["transport"]["zenoh"]["tls"]
            for name in process_names(p.inv):
                for path in (tls["root_ca"], tls["certificate"].replace("{name}", name),
                             tls["private_key"].replace("{name}", name)):
                    origin, files = tls_files_seen(p, path, tmp_path)
                    secret, _, key = origin.partition("/")
                    assert secret in secrets and key in secrets[secret], f"{p.label}: {path} is {origin}"
                    assert key == Path(path).name, f"{p.label}: {path} holds {origin}"
                    # The process sees no private key but its own.
                    for seen, came_from in files.items():
                        if seen.endswith(".key"):
                            assert seen == f"{name}.key", f"{p.label}: {name} also sees {came_from}"


def test_each_actor_pod_copies_only_its_own_pair_out_of_the_actor_secret(all_pods, tmp_path):
    # Every ordinal scaling can reach: the init container leaves ca.pem and this pod's pair, and
    # the actor container mounts that emptyDir, not the Secret holding every pair.
    for variant, ps in all_pods.items():
        actors = [p for p in ps if p.workload["metadata"]["name"] == "pickfleet-actor"]
        assert len(actors) == actors[0].config["transport"]["max_actors"]
        for p in actors:
            (name,) = process_names(p.inv)
            volume, _ = mounted(p.container, p.spec, p.config["transport"]["zenoh"]["tls"]["root_ca"])
            assert "emptyDir" in volume and volume["emptyDir"].get("medium") == "Memory", p.label
            left = init_container_files(variant, p.workload, p.ordinal, tmp_path)[volume["name"]]
            assert left == {"ca.pem": "pickfleet-actor-tls/ca.pem",
                            f"{name}.pem": f"pickfleet-actor-tls/{name}.pem",
                            f"{name}.key": f"pickfleet-actor-tls/{name}.key"}, f"{p.label}: {left}"
            mounts = {m["name"] for m in p.container["volumeMounts"]}
            secret_volumes = {v["name"] for v in p.spec["volumes"] if "secret" in v}
            assert not mounts & secret_volumes, f"{p.label}: the actor container mounts a Secret"


def image_user() -> tuple[int, int]:
    m = re.search(r"^USER (\d+):(\d+)$", DOCKERFILE.read_text(), re.M)
    assert m, "the Dockerfile's USER must be numeric uid:gid (runAsNonRoot can check it)"
    return int(m.group(1)), int(m.group(2))


def test_every_mounted_secret_and_config_file_is_readable_by_the_pods_user():
    # Kubernetes writes Secret and ConfigMap files as root, in group fsGroup when that is set,
    # with defaultMode (0644 when unset): a non-root process reads them through the group or
    # the world bits.
    for v in VARIANTS:
        for w in workloads(resources(v)):
            spec = w["spec"]["template"]["spec"]
            pod_ctx = spec.get("securityContext", {})
            for c in spec.get("initContainers", []) + spec["containers"]:
                ctx = {**pod_ctx, **c.get("securityContext", {})}
                if is_pickfleet(c):
                    uid, gid = image_user()
                    assert ctx.get("runAsNonRoot") and ctx.get("runAsUser") == uid, (
                        f"{v}: {c['name']} must run as the image's user {uid}")
                    assert ctx.get("runAsGroup") == gid, c["name"]
                uid = ctx.get("runAsUser", 0 if not is_pickfleet(c) else image_user()[0])
                volumes = {vol["name"]: vol for vol in spec.get("volumes", [])}
                for m in c.get("volumeMounts", []):
                    vol = volumes.get(m["name"], {})
                    source = vol.get("secret") or vol.get("configMap")
                    if source is None:
                        continue
                    mode = source.get("defaultMode", 0o644)
                    readable = (uid == 0 or mode & 0o004
                                or (mode & 0o040 and pod_ctx.get("fsGroup") is not None))
                    assert readable, (f"{v}: {w['metadata']['name']}: {c['name']} (uid {uid}) cannot "
                                      f"read {m['mountPath']} (mode {mode:o}, fsGroup {pod_ctx.get('fsGroup')})")


def test_each_actor_pod_is_one_actor_whose_id_is_its_ordinal(all_pods):
    for variant, ps in all_pods.items():
        actors = [p for p in ps if p.workload["metadata"]["name"] == "pickfleet-actor"]
        names = [process_names(p.inv) for p in actors]
        assert names == [[f"actor-{p.ordinal}"] for p in actors], variant
        w = actors[0].workload
        assert w["kind"] == "StatefulSet" and w["spec"]["podManagementPolicy"] == "Parallel"
        max_actors = actors[0].config["transport"]["max_actors"]
        assert len(actors) == max_actors and w["spec"]["replicas"] <= max_actors
        for p in ps:
            if p.workload["metadata"]["name"] == "pickfleet-learner":
                assert p.config["transport"]["max_actors"] == max_actors, "learner and actors differ"


def metrics_port(p: Pod, name: str) -> int:
    m = p.config["metrics"]["port"]
    kind, _, index = name.partition("-")
    if kind == "learner":
        return m
    if kind == "actor":
        return m + 1 + int(index)
    return m + 1 + p.config["transport"]["max_actors"] + int(index)


def test_metrics_port_matches_container_port_probes_and_scrape_annotations(all_pods):
    for ps in all_pods.values():
        for p in ps:
            (name,) = process_names(p.inv)
            port = metrics_port(p, name)
            assert p.port("metrics") == port, f"{p.label}: {name} serves metrics on {port}"
            ann = p.workload["spec"]["template"]["metadata"]["annotations"]
            assert ann["prometheus.io/scrape"] == "true" and ann["prometheus.io/path"] == "/metrics"
            assert int(ann["prometheus.io/port"]) == port, p.label
            for probe in ("readinessProbe", "livenessProbe"):
                get = p.container[probe]["httpGet"]
                assert get["port"] in ("metrics", port) and get["path"] == "/metrics", p.label


def services(variant: str) -> dict[str, dict]:
    return {r["metadata"]["name"]: r for r in resources(variant) if r["kind"] == "Service"}


def selected(variant: str, service: dict) -> list[dict]:
    sel = service["spec"]["selector"]
    return [w for w in workloads(resources(variant))
            if sel.items() <= w["spec"]["template"]["metadata"]["labels"].items()]


def test_services_and_selectors_reach_the_ports_they_name():
    for v in VARIANTS:
        for name, svc in services(v).items():
            targets = selected(v, svc)
            assert targets, f"{v}: Service {name} selects no pod"
            for port in svc["spec"]["ports"]:
                for w in targets:
                    ports = {(p["name"], p["containerPort"]) for c in w["spec"]["template"]["spec"]["containers"]
                             for p in c.get("ports", [])}
                    target = port.get("targetPort", port["port"])
                    assert any(target in (n, cp) for n, cp in ports), f"{v}: {name}:{port['port']} → {target}"
        for w in workloads(resources(v)):
            labels = w["spec"]["template"]["metadata"]["labels"]
            assert w["spec"]["selector"]["matchLabels"].items() <= labels.items(), w["metadata"]["name"]
            if w["kind"] == "StatefulSet":
                gov = services(v)[w["spec"]["serviceName"]]
                assert gov["spec"].get("clusterIP") == "None", f"{w['metadata']['name']}: governing Service not headless"


def service_port_for(variant: str, host: str, port: int) -> tuple[dict, dict]:
    svcs = services(variant)
    assert host in svcs, f"{variant}: {host} is not a Service"
    ports = [p for p in svcs[host]["spec"]["ports"] if p["port"] == port]
    assert ports, f"{variant}: Service {host} has no port {port}"
    return svcs[host], ports[0]


def router_listen(variant: str) -> tuple[int, dict]:
    router = find(resources(variant), "Deployment", "pickfleet-router")
    c = router["spec"]["template"]["spec"]["containers"][0]
    args = c["args"]
    config = args[args.index("--config") + 1]
    text = file_in_pod(variant, c, router["spec"]["template"]["spec"], config)
    m = re.search(r'"listen":\s*\{\s*"endpoints":\s*\[\s*"([^"]+)"', text)
    return endpoint(m.group(1))[2], c


# Prometheus as ops/k8s/base/network-policy.yaml takes it to run, and pods that must be refused:
# one outside the fleet in its namespace, one with the fleet's labels in another namespace, one
# with Prometheus' labels outside `monitoring`.
PROMETHEUS = Peer("monitoring", (("app.kubernetes.io/name", "prometheus"),))
OUTSIDERS = [
    Peer("pickfleet", (("app", "debug-shell"),)),
    Peer("default", (("app.kubernetes.io/name", "pickfleet-actor"), ("app.kubernetes.io/part-of", "pickfleet"))),
    Peer("default", (("app.kubernetes.io/name", "prometheus"),)),
]


def fleet_peers(variant: str) -> list[Peer]:
    namespace = kustomization(variant)["namespace"]
    return [Peer(namespace, tuple(sorted(w["spec"]["template"]["metadata"]["labels"].items())))
            for w in workloads(resources(variant))]


def test_a_network_policy_admits_the_fleet_to_the_zenoh_ports_and_prometheus_to_the_metrics_ports():
    for v in VARIANTS:
        policies = [r for r in resources(v) if r["kind"] == "NetworkPolicy"]
        for w in workloads(resources(v)):
            labels = w["spec"]["template"]["metadata"]["labels"]
            assert any(selector_matches(pol["spec"]["podSelector"], labels) for pol in policies), (
                f"{v}: no NetworkPolicy selects {w['metadata']['name']}: anyone may connect to it")
            for c in w["spec"]["template"]["spec"]["containers"]:
                for port in c.get("ports", []):
                    where = f"{v}: {w['metadata']['name']}:{port.get('name', port['containerPort'])}"
                    for peer in OUTSIDERS:
                        assert not network_admits(v, w, port, peer), f"{where} admits {peer}"
                    fleet = [network_admits(v, w, port, peer) for peer in fleet_peers(v)]
                    prometheus = network_admits(v, w, port, PROMETHEUS)
                    if port.get("name") == "metrics":
                        assert prometheus and not any(fleet), f"{where}: Prometheus only"
                    else:
                        assert port.get("name") == "zenoh", f"{where}: a port no test expects"
                        assert all(fleet) and not prometheus, f"{where}: the fleet's pods only"


def test_every_endpoint_a_pod_dials_is_admitted_by_the_network_policies(all_pods):
    for variant, ps in all_pods.items():
        namespace = kustomization(variant)["namespace"]
        for p in ps:
            me = Peer(namespace, tuple(sorted(p.workload["spec"]["template"]["metadata"]["labels"].items())))
            for ep in p.config["transport"]["zenoh"]["connect"]:
                _, host, port = endpoint(ep)
                svc, sp = service_port_for(variant, host, port)
                for w in selected(variant, svc):
                    targets = [cp for c in w["spec"]["template"]["spec"]["containers"]
                               for cp in c.get("ports", []) if sp.get("targetPort", port) in (cp.get("name"), cp["containerPort"])]
                    assert targets, f"{p.label}: {ep} reaches no container port of {w['metadata']['name']}"
                    for target in targets:
                        assert network_admits(variant, w, target, me), f"{p.label}: {ep} is refused"


def test_the_learner_listens_where_its_service_points_and_everyone_dials_a_service(all_pods, made_certs):
    for variant, ps in all_pods.items():
        for p in ps:
            z = p.config["transport"]["zenoh"]
            for ep in z["listen"]:
                scheme, _, port = endpoint(ep)
                assert scheme == "tls" and port == p.port("zenoh"), f"{p.label}: listens on {ep}"
                svc, sp = service_port_for(variant, "pickfleet-learner", port)
                assert sp["targetPort"] in ("zenoh", port)
            if process_names(p.inv) == ["learner"] and z["mode"] == "peer":
                assert z["listen"], f"{p.label}: a peer-to-peer learner must listen"
            if process_names(p.inv) != ["learner"] or z["mode"] == "client":
                assert z["connect"], f"{p.label}: connects nowhere"
            for ep in z["connect"]:
                scheme, host, port = endpoint(ep)
                svc, sp = service_port_for(variant, host, port)
                # What the Service leads to listens on that port …
                if host == "pickfleet-router":
                    assert router_listen(variant)[0] == port
                    assert z["mode"] == "client", f"{p.label}: through the router, a client"
                    cert = "router"
                else:
                    learners = [q for q in ps if process_names(q.inv) == ["learner"]]
                    assert any(endpoint(e)[2] == port for q in learners
                               for e in q.config["transport"]["zenoh"]["listen"]), f"{p.label}: {ep}"
                    cert = "learner"
                # … and its certificate names the host dialled (transport.zenoh.tls.verify_name).
                assert host in made_certs.hosts[cert], f"{cert}'s certificate does not name {host}"


def test_the_learner_keeps_its_checkpoints_on_a_persistent_volume_and_resumes(all_pods):
    for variant, ps in all_pods.items():
        (p,) = [p for p in ps if process_names(p.inv) == ["learner"]]
        assert p.workload["kind"] == "StatefulSet" and p.workload["spec"]["replicas"] == 1
        assert ("resume", None) in p.inv.flags, f"{variant}: the learner must run with --resume"
        volume, _ = mounted(p.container, p.spec, p.config["checkpoint"]["dir"] + "/x")
        claims = [t["metadata"]["name"] for t in p.workload["spec"]["volumeClaimTemplates"]]
        assert volume.get("volumeClaimTemplate") and volume["name"] in claims, variant
        # The volume is writable by the image's non-root user through its group.
        assert p.spec["securityContext"].get("fsGroup") == image_user()[1], variant
        grace = p.spec["terminationGracePeriodSeconds"]
        assert grace > p.config["fleet"]["shutdown_grace_secs"], "the final checkpoint needs the grace"
        assert p.config["learner"]["total_env_steps"] == 0 and p.config["learner"]["max_secs"] == 0, (
            "a learner that ends its budget would be restarted by the StatefulSet")


def test_every_pod_has_resource_requests_and_memory_limits():
    for v in VARIANTS:
        for w in workloads(resources(v)):
            spec = w["spec"]["template"]["spec"]
            for c in spec.get("initContainers", []) + spec["containers"]:
                r = c["resources"]
                assert r["requests"]["cpu"] and r["requests"]["memory"] and r["limits"]["memory"], c["name"]


# --- Prometheus --------------------------------------------------------------------------------

def sanitize(name: str) -> str:
    return re.sub(r"[^a-zA-Z0-9_]", "_", name)


def relabel(labels: dict[str, str], rules: list[dict]) -> dict[str, str] | None:
    """Prometheus' relabelling as far as ops/k8s/prometheus.yml uses it (keep, replace)."""
    labels = dict(labels)
    for rule in rules:
        value = rule.get("separator", ";").join(labels.get(l, "") for l in rule.get("source_labels", []))
        m = re.fullmatch(rule.get("regex", "(.*)"), value)
        action = rule.get("action", "replace")
        if action == "keep":
            if not m:
                return None
        elif action == "replace":
            if m:
                template = re.sub(r"\$\{?(\w+)\}?", r"\\g<\1>", rule.get("replacement", "$1"))
                labels[rule["target_label"]] = m.expand(template)
        else:
            raise AssertionError(f"relabel action {action} is not modelled")
    return labels


def discovered_targets(workload: dict) -> list[dict[str, str]]:
    """What Kubernetes pod discovery gives for one pod of the workload: a target per container
    port, with the pod's labels and annotations as meta labels."""
    meta = workload["spec"]["template"]["metadata"]
    base = {"__meta_kubernetes_pod_name": f"{workload['metadata']['name']}-0",
            "__metrics_path__": "/metrics"}
    for k, v in meta.get("labels", {}).items():
        base[f"__meta_kubernetes_pod_label_{sanitize(k)}"] = v
    for k, v in meta.get("annotations", {}).items():
        base[f"__meta_kubernetes_pod_annotation_{sanitize(k)}"] = v
    out = []
    for c in workload["spec"]["template"]["spec"]["containers"]:
        for port in c.get("ports", []):
            out.append({**base, "__address__": f"10.0.0.1:{port['containerPort']}",
                        "__meta_kubernetes_pod_container_port_name": port.get("name", "")})
    return out


def test_the_prometheus_jobs_scrape_each_annotated_pod_once_on_its_metrics_port():
    jobs = yaml.safe_load((K8S / "prometheus.yml").read_text())["scrape_configs"]
    local = yaml.safe_load((REPO / "ops/prometheus/prometheus.yml").read_text())["scrape_configs"]
    # The job names the alerts and the Grafana dashboard select on.
    assert sorted(j["job_name"] for j in jobs) == sorted(j["job_name"] for j in local)
    for v in VARIANTS:
        namespace = kustomization(v)["namespace"]
        for w in workloads(resources(v)):
            ann = w["spec"]["template"]["metadata"].get("annotations", {})
            targets = []
            for job in jobs:
                (sd,) = job["kubernetes_sd_configs"]
                assert sd["role"] == "pod" and namespace in sd["namespaces"]["names"], job["job_name"]
                for t in discovered_targets(w):
                    kept = relabel(t, job["relabel_configs"])
                    if kept is not None:
                        targets.append((job["job_name"], kept))
            name = w["metadata"]["name"]
            if ann.get("prometheus.io/scrape") != "true":
                assert not targets, f"{v}: {name} is not annotated for scraping but a job keeps it"
                continue
            assert len(targets) == 1, f"{v}: {name}: {len(targets)} scrape targets, not 1"
            job, labels = targets[0]
            assert labels["__address__"].endswith(f":{ann['prometheus.io/port']}"), (v, name, labels)
            assert labels["__metrics_path__"] == ann["prometheus.io/path"]
            assert job.removesuffix("s") == name, f"{v}: {name} is scraped by job {job}"


def test_promtool_accepts_the_scrape_jobs(tmp_path):
    # Debian's Prometheus (what ops/scripts/test.sh installs) is built without Kubernetes
    # discovery, so promtool checks a copy whose discovery is a static target: the rest of each
    # job (relabelling, its regexes and actions) as Prometheus parses it.
    promtool = shutil.which("promtool")
    if promtool is None:
        pytest.skip("no promtool on PATH (Debian package prometheus)")
    config = yaml.safe_load((K8S / "prometheus.yml").read_text())
    for job in config["scrape_configs"]:
        assert job.pop("kubernetes_sd_configs")
        job["static_configs"] = [{"targets": ["10.0.0.1:9450"]}]
    (tmp_path / "prometheus.yml").write_text(yaml.safe_dump(config))
    out = subprocess.run([promtool, "check", "config", "prometheus.yml"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr


# --- the image -------------------------------------------------------------------------------

def test_every_pickfleet_pod_runs_the_image_the_dockerfile_documents():
    image = dockerfile_image()
    text = DOCKERFILE.read_text()
    assert f"docker build -f ops/docker/Dockerfile -t {image} ." in text
    count = 0
    for v in VARIANTS:
        for w in workloads(resources(v)):
            for c in w["spec"]["template"]["spec"]["containers"]:
                if c["name"] != "zenohd":
                    assert c["image"] == image, f"{v}: {c['name']} runs {c['image']}, not {image}"
                    count += 1
    assert count == 6


def test_the_image_tag_is_the_workspace_version():
    version = tomllib.loads((REPO / "Cargo.toml").read_text())["workspace"]["package"]["version"]
    assert dockerfile_image() == f"pickfleet:{version}"


def test_the_build_stage_rust_builds_every_locked_crate():
    # cargo refuses a crate whose rust-version is above the toolchain's: the image's Rust must
    # be at least every rust-version in the lock file's Linux graph (read offline).
    m = re.search(r"^FROM rust:(\d+)\.(\d+)-\S+ AS build$", DOCKERFILE.read_text(), re.M)
    assert m, "the build stage is not `FROM rust:X.Y-… AS build`"
    image = (int(m.group(1)), int(m.group(2)))
    meta = subprocess.run(["cargo", "metadata", "--locked", "--offline", "--format-version", "1",
                           "--filter-platform", "x86_64-unknown-linux-gnu"],
                          capture_output=True, text=True, cwd=REPO, timeout=120)
    assert meta.returncode == 0, meta.stderr
    data = json.loads(meta.stdout)
    resolved = {n["id"] for n in data["resolve"]["nodes"]}
    needs = [(tuple(int(x) for x in p["rust_version"].split(".")[:2]), p["name"])
             for p in data["packages"] if p["id"] in resolved and p.get("rust_version")]
    assert len(needs) > 10
    highest = max(needs)
    assert image >= highest[0], f"{highest[1]} needs Rust {highest[0]}, the image has {image}"


def test_the_router_image_is_the_zenoh_version_pickfleet_links():
    lock = (REPO / "Cargo.lock").read_text()
    version = re.search(r'name = "zenoh"\nversion = "([^"]+)"', lock).group(1)
    router = find(resources("router"), "Deployment", "pickfleet-router")
    assert router["spec"]["template"]["spec"]["containers"][0]["image"] == f"eclipse/zenoh:{version}"


def dockerfile_instructions() -> list[tuple[str, str]]:
    return dockerfile_instructions_of(DOCKERFILE.read_text())


def dockerfile_instructions_of(text: str) -> list[tuple[str, str]]:
    text = re.sub(r"\\\n", " ", text)
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            op, _, rest = line.partition(" ")
            out.append((op.upper(), rest.strip()))
    return out


def test_the_dockerfile_copies_only_what_the_repository_has():
    copies = 0
    for op, rest in dockerfile_instructions():
        if op in ("COPY", "ADD") and "--from=" not in rest:
            *sources, _dest = rest.split()
            for s in sources:
                assert (REPO / s).exists(), f"COPY {s}: not in the repository"
                copies += 1
    assert copies >= 5
    members = tomllib.loads((REPO / "Cargo.toml").read_text())["workspace"]["members"]
    copied = {rest.split()[0] for op, rest in dockerfile_instructions() if op == "COPY" and "--from=" not in rest}
    for m in members:
        assert m.split("/")[0] in copied, f"workspace member {m} is not copied into the build stage"
    ignore = (DOCKERFILE.parent / "Dockerfile.dockerignore").read_text().split()
    assert "ops/k8s/base/certs" in ignore and "target" in ignore


def dockerignored(relative: str, patterns: list[str]) -> bool:
    """Whether the .dockerignore `patterns` leave `relative` (a path from the context root) out
    of the build context: Docker's matching as far as that file uses it (`**/` for any depth,
    `*` within a name, a directory taking its contents with it; no `!` exceptions)."""
    parts = relative.split("/")
    for depth in range(1, len(parts) + 1):
        prefix = "/".join(parts[:depth])
        for pattern in patterns:
            assert not pattern.startswith("!"), "exceptions in .dockerignore are not modelled"
            if fnmatch.fnmatchcase(prefix, pattern) or (
                    pattern.startswith("**/") and fnmatch.fnmatchcase(prefix, pattern[3:])):
                return True
    return False


def build_stage_context(into: Path) -> None:
    """What the build stage's COPY instructions put under its WORKDIR, copied from the
    repository into `into`, with the .dockerignore applied: the tree `cargo build` sees there."""
    build = DOCKERFILE.read_text().split("\nFROM ")[1]
    workdir = re.search(r"^WORKDIR (\S+)$", build, re.M).group(1)
    patterns = [line.strip() for line in (DOCKERFILE.parent / "Dockerfile.dockerignore").read_text().splitlines()
                if line.strip() and not line.startswith("#")]

    def ignore(directory: str, names: list[str]) -> set[str]:
        here = Path(directory).relative_to(REPO)
        return {n for n in names if dockerignored((here / n).as_posix(), patterns)}

    copies = [rest for op, rest in dockerfile_instructions_of(build) if op == "COPY" and "--from=" not in rest]
    assert copies, "the build stage copies nothing"
    for rest in copies:
        *sources, dest = rest.split()
        target = into / dest if not dest.startswith("/") else into / Path(dest).relative_to(workdir)
        for s in sources:
            assert not dockerignored(s, patterns), f"COPY {s}: left out by the .dockerignore"
            source = REPO / s
            if source.is_dir():
                shutil.copytree(source, target, ignore=ignore, dirs_exist_ok=True)
            elif dest.endswith("/"):
                target.mkdir(parents=True, exist_ok=True)
                shutil.copy2(source, target / source.name)
            else:
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(source, target)


def test_the_build_stage_context_resolves_every_locked_crate_offline(tmp_path):
    # `cargo build --locked` in the image sees only what the build stage copies: every path
    # dependency and [patch] source of the workspace must be in it, and the lock file must still
    # hold (cargo metadata --locked reads the same manifests, offline, from the local registry).
    context = tmp_path / "src"
    context.mkdir()
    build_stage_context(context)
    # The image's platform only: the registry cache holds what a Linux build downloads.
    meta = subprocess.run(["cargo", "metadata", "--locked", "--offline", "--format-version", "1",
                           "--filter-platform", "x86_64-unknown-linux-gnu"],
                          capture_output=True, text=True, cwd=context, timeout=120,
                          env={**os.environ, "CARGO_TARGET_DIR": str(tmp_path / "target")})
    assert meta.returncode == 0, f"cargo metadata in the build stage's context failed:\n{meta.stderr}"
    data = json.loads(meta.stdout)
    local = {Path(p["manifest_path"]).parent for p in data["packages"] if p["source"] is None}
    assert all(context in d.parents for d in local), sorted(map(str, local))
    assert len(local) >= len(tomllib.loads((REPO / "Cargo.toml").read_text())["workspace"]["members"])


def test_the_image_holds_the_shipped_models_and_the_torch_the_scripts_install(all_pods):
    text = DOCKERFILE.read_text()
    torch = re.search(r'TORCH_VERSION="\$\{TORCH_VERSION:-([^}]+)\}"',
                      (REPO / "ops/scripts/setup-torch.sh").read_text()).group(1)
    assert f"ARG TORCH_VERSION={torch}" in text
    runtime = text.split("\nFROM ")[-1]
    workdir = re.search(r"^WORKDIR (\S+)$", runtime, re.M).group(1)
    assert re.search(r"^COPY models models$", runtime, re.M) and re.search(r"^COPY config config$", runtime, re.M)
    for ps in all_pods.values():
        for p in ps:
            cods = p.config["policy"]["cods_weights"]
            assert not cods.startswith("/") and cods.startswith("models/"), cods
            assert (REPO / cods).is_file(), f"{cods} (resolved in {workdir} in the image)"


# --- the certificates and the router ---------------------------------------------------------

@dataclass
class MadeCerts:
    dir: Path
    files: set[str]
    hosts: dict[str, list[str]]


@pytest.fixture(scope="module")
def made_certs(tmp_path_factory):
    out_dir = tmp_path_factory.mktemp("certs")
    run = subprocess.run(["bash", str(K8S / "make-certs.sh")], capture_output=True, text=True,
                         env={"PATH": "/usr/bin:/bin", "PICKFLEET": str(binary()),
                              "CERTS_DIR": str(out_dir)}, timeout=120)
    assert run.returncode == 0, run.stderr
    hosts = {}
    for m in re.finditer(r"\(CN ([^,]+), hosts \[([^\]]*)\]\)", run.stdout + run.stderr):
        hosts[m.group(1)] = re.findall(r'"([^"]+)"', m.group(2))
    files = {p.name for p in out_dir.iterdir()}
    again = subprocess.run(["bash", str(K8S / "make-certs.sh")], capture_output=True, text=True,
                           env={"PATH": "/usr/bin:/bin", "PICKFLEET": str(binary()),
                                "CERTS_DIR": str(out_dir)}, timeout=120)
    assert again.returncode == 0, f"make-certs.sh is not idempotent: {again.stderr}"
    return MadeCerts(out_dir, files, hosts)


def test_make_certs_issues_every_name_the_fleet_uses(made_certs):
    assert {"ca.pem", "ca.key", "learner.pem", "router.pem", "evaluator-0.pem"} <= made_certs.files
    assert all(f"actor-{i}.pem" in made_certs.files and f"actor-{i}.key" in made_certs.files for i in range(16))
    for name in ("learner", "router", "actor-3", "evaluator-0"):
        assert name in made_certs.hosts, f"no certificate with CN {name}"
    # ca.key never reaches the cluster.
    for v in VARIANTS:
        for keys in generated_secrets(v).values():
            assert "ca.key" not in keys


def test_the_router_config_is_what_certs_router_config_prints_for_its_mounts_and_actors():
    variant = "router"
    port, c = router_listen(variant)
    router = find(resources(variant), "Deployment", "pickfleet-router")
    spec = router["spec"]["template"]["spec"]
    text = file_in_pod(variant, c, spec, c["args"][c["args"].index("--config") + 1])
    tls_volume, _ = mounted(c, spec, "/etc/pickfleet/tls/ca.pem")
    mount = [m["mountPath"] for m in c["volumeMounts"] if m["name"] == tls_volume["name"]][0]
    max_actors = tomllib.loads(generated_configmaps(variant)["pickfleet-config"]["cluster.toml"])["transport"]["max_actors"]
    expected = pickfleet("certs", "router-config", "--dir", mount, "--actors", str(max_actors),
                         "--listen", f"tls/0.0.0.0:{port}").stdout
    assert strip_comments(text) == expected, (
        "ops/k8s/router/zenohd.json5 is not `pickfleet certs router-config --dir "
        f"{mount} --actors {max_actors}`: regenerate it")
    keys = generated_secrets(variant)[tls_volume["secret"]["secretName"]]
    for f in re.findall(r'"/etc/pickfleet/tls/([^"]+)"', text):
        assert f in keys, f"the router reads {f}, which its Secret lacks"
    assert port == [p["containerPort"] for p in c["ports"] if p["name"] == "zenoh"][0]
