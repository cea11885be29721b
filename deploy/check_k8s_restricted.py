"""Checks maxent's Kubernetes manifests against the "restricted" Pod Security Standard and the
project's own rules: resource limits on every container, probes on every maxent container, no
image tagged `latest` (or untagged), a read-only root file system for maxent's containers, and a
NetworkPolicy that admits only actors and the learner to replay's gRPC port.

    python deploy/check_k8s_restricted.py deploy/k8s/*.yaml

Prints one line per violation and exits 1 if there is any (0 and "ok" otherwise). The restricted
rules checked (kubernetes.io/docs/concepts/security/pod-security-standards, v1.30): no
privileged containers, host namespaces, hostPath volumes or host ports; volume types from the
allowed list; runAsNonRoot true and runAsUser not 0; seccompProfile RuntimeDefault or Localhost;
allowPrivilegeEscalation false; capabilities drop ALL and add nothing but NET_BIND_SERVICE; no
unsafe sysctls, AppArmor or SELinux overrides.
"""

import sys

import yaml

ALLOWED_VOLUMES = {
    "configMap", "csi", "downwardAPI", "emptyDir", "ephemeral", "persistentVolumeClaim",
    "projected", "secret",
}
WORKLOADS = {"Deployment", "StatefulSet", "DaemonSet", "Job", "ReplicaSet", "Pod"}


def pod_spec(doc):
    if doc["kind"] == "Pod":
        return doc["spec"]
    return doc["spec"]["template"]["spec"]


def check_pod(name, spec, errors):
    def bad(msg):
        errors.append(f"{name}: {msg}")

    psc = spec.get("securityContext") or {}
    for k in ("hostNetwork", "hostPID", "hostIPC"):
        if spec.get(k):
            bad(f"{k} is set")
    for v in spec.get("volumes") or []:
        kinds = set(v) - {"name"}
        if not kinds <= ALLOWED_VOLUMES:
            bad(f"volume {v['name']} is of type {sorted(kinds - ALLOWED_VOLUMES)}")
    for s in psc.get("sysctls") or []:
        bad(f"sysctl {s.get('name')} is set")
    containers = (spec.get("initContainers") or []) + spec["containers"]
    for c in containers:
        cn = f"{name}/{c['name']}"
        csc = c.get("securityContext") or {}

        def eff(key):
            return csc.get(key, psc.get(key))

        if csc.get("privileged"):
            errors.append(f"{cn}: privileged")
        if eff("runAsNonRoot") is not True:
            errors.append(f"{cn}: runAsNonRoot is not true")
        if eff("runAsUser") == 0:
            errors.append(f"{cn}: runs as user 0")
        sec = eff("seccompProfile") or {}
        if sec.get("type") not in ("RuntimeDefault", "Localhost"):
            errors.append(f"{cn}: seccompProfile is {sec.get('type')!r}, not RuntimeDefault or Localhost")
        if csc.get("allowPrivilegeEscalation") is not False:
            errors.append(f"{cn}: allowPrivilegeEscalation is not false")
        caps = csc.get("capabilities") or {}
        if "ALL" not in (caps.get("drop") or []):
            errors.append(f"{cn}: capabilities do not drop ALL")
        if set(caps.get("add") or []) - {"NET_BIND_SERVICE"}:
            errors.append(f"{cn}: adds capabilities {caps.get('add')}")
        for k in ("seLinuxOptions", "appArmorProfile", "procMount"):
            if k in csc:
                errors.append(f"{cn}: sets {k}")
        for p in c.get("ports") or []:
            if p.get("hostPort"):
                errors.append(f"{cn}: hostPort {p['hostPort']}")
        # The project's own rules.
        image = c.get("image", "")
        tag = image.rsplit("/", 1)[-1].partition(":")[2]
        if tag in ("", "latest"):
            errors.append(f"{cn}: image {image!r} is untagged or :latest")
        limits = (c.get("resources") or {}).get("limits") or {}
        if "memory" not in limits:
            errors.append(f"{cn}: no memory limit")
        if image.startswith("maxent:") or "/maxent:" in image:
            if csc.get("readOnlyRootFilesystem") is not True:
                errors.append(f"{cn}: root file system is not read-only")
            if "cpu" not in limits:
                errors.append(f"{cn}: no cpu limit")
            if not (c.get("readinessProbe") and c.get("livenessProbe")):
                errors.append(f"{cn}: lacks a readiness or liveness probe")


def check_replay_policy(docs, errors):
    policies = [d for d in docs if d["kind"] == "NetworkPolicy"]
    for p in policies:
        sel = p["spec"]["podSelector"].get("matchLabels") or {}
        if sel.get("app.kubernetes.io/component") != "replay":
            continue
        grpc_rules = [r for r in p["spec"].get("ingress") or [] if any(pt.get("port") == 50051 for pt in r.get("ports") or [])]
        if not grpc_rules:
            errors.append("NetworkPolicy for replay admits nothing to port 50051")
        for r in grpc_rules:
            froms = r.get("from") or []
            if not froms:
                errors.append("NetworkPolicy for replay admits every peer to port 50051")
            for f in froms:
                exprs = (f.get("podSelector") or {}).get("matchExpressions") or []
                comp = [e for e in exprs if e["key"] == "app.kubernetes.io/component"]
                labels = (f.get("podSelector") or {}).get("matchLabels") or {}
                allowed = set(comp[0]["values"]) if comp else {labels.get("app.kubernetes.io/component")}
                if "namespaceSelector" in f or "ipBlock" in f or not allowed <= {"actor", "learner"}:
                    errors.append(f"NetworkPolicy for replay admits {f} to port 50051")
        return
    errors.append("no NetworkPolicy selects the replay pods")


def main(paths):
    docs = []
    for p in paths:
        with open(p) as f:
            docs += [d for d in yaml.safe_load_all(f) if d]
    errors = []
    for d in docs:
        if d["kind"] in WORKLOADS:
            check_pod(f"{d['kind']}/{d['metadata']['name']}", pod_spec(d), errors)
    check_replay_policy(docs, errors)
    for e in errors:
        print(e)
    if errors:
        sys.exit(1)
    print(f"ok: {sum(d['kind'] in WORKLOADS for d in docs)} workloads meet the restricted profile and the project's rules")


if __name__ == "__main__":
    main(sys.argv[1:])
