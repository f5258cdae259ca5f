#!/usr/bin/env bash
# Renders every kustomization under deploy/k8s and validates each manifest offline against the
# Kubernetes JSON schemas (strict: unknown fields fail), so a typo fails CI.
# Uses kubectl's built-in kustomize and kubernetes-validate (PyPI, bundles the schemas).
set -euo pipefail
cd "$(dirname "$0")"
K8S_VERSION=${FIDVR_K8S_VERSION:-1.30.0}
if ! command -v kubectl >/dev/null 2>&1; then
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq && apt-get install -y -qq --no-install-recommends kubectl >/dev/null 2>&1 ||
        apt-get install -y -qq --no-install-recommends kubernetes-client >/dev/null
fi
if ! command -v kubernetes-validate >/dev/null 2>&1; then
    python3 -m pip install -q kubernetes-validate
fi
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT
for dir in base overlays/*/; do
    name=$(echo "${dir%/}" | tr '/' '-')
    kubectl kustomize "$dir" >"$OUT/$name.yaml"
    # One file per document, so a failure names the object.
    python3 - "$OUT/$name.yaml" "$OUT/$name" <<'PY'
import sys, pathlib
text = pathlib.Path(sys.argv[1]).read_text()
out = pathlib.Path(sys.argv[2]); out.mkdir()
for k, doc in enumerate(d for d in text.split("\n---\n") if d.strip()):
    (out / f"{k:02d}.yaml").write_text(doc)
PY
    kubernetes-validate --strict --quiet -k "$K8S_VERSION" "$OUT/$name"/*.yaml
    echo "k8s: $dir renders $(ls "$OUT/$name" | wc -l) manifests, all valid against Kubernetes $K8S_VERSION (strict)"
done
