#!/usr/bin/env bash
# Build dist/dvf_geo_qgis.zip for QGIS's Plugins > Manage and Install Plugins > Install from ZIP:
# one top-level folder dvf_geo_qgis/ (the styles of qgis_plugin/styles/ are refreshed into it).
# Usage: scripts/build-plugin.sh [OUTPUT.zip]   (default dist/dvf_geo_qgis.zip)
set -euo pipefail
cd "$(dirname "$0")/.."
SRC=qgis_plugin/dvf_geo_qgis
OUT=${1:-dist/dvf_geo_qgis.zip}
cp qgis_plugin/styles/*.qml "$SRC/styles/"
mkdir -p "$(dirname "$OUT")"
PY=$(command -v python3)
"$PY" - "$SRC" "$OUT" <<'PYEOF'
import sys, zipfile
from pathlib import Path
src, out = Path(sys.argv[1]), Path(sys.argv[2])
skip_dirs = {"__pycache__", ".pytest_cache"}
tmp = out.with_suffix(".zip.tmp")
with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
    for path in sorted(src.rglob("*")):
        rel = path.relative_to(src)
        if path.is_dir() or skip_dirs & set(rel.parts) or path.suffix in {".pyc", ".pyo"}:
            continue
        z.write(path, f"{src.name}/{rel.as_posix()}")
tmp.replace(out)
with zipfile.ZipFile(out) as z:
    names = z.namelist()
assert {n.split("/")[0] for n in names} == {src.name}, names
for need in ("metadata.txt", "__init__.py", "icon.svg"):
    assert f"{src.name}/{need}" in names, need
print(f"{out}: {len(names)} files")
PYEOF
