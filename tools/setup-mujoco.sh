#!/usr/bin/env bash
# Puts MuJoCo 3.17.0 (from the PyPI wheel `mujoco==3.17.0`) into third_party/mujoco, where
# .cargo/config.toml points mujoco-rs (MUJOCO_DYNAMIC_LINK_DIR) and our build.rs points the
# binaries' rpath. Idempotent and quick once done; the README's commands and .ci/run call it.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
dir="$root/third_party/mujoco"
version=3.17.0
if [ -e "$dir/lib/libmujoco.so" ] && [ -e "$dir/include/mujoco/mujoco.h" ] && [ "$(cat "$dir/VERSION" 2>/dev/null)" = "$version" ]; then
  exit 0
fi
echo "setting up MuJoCo $version in $dir (from PyPI)" >&2
rm -rf "$dir"
mkdir -p "$dir/wheel" "$dir/lib" "$dir/include"
python3 -m pip download --quiet --disable-pip-version-check --no-deps "mujoco==$version" -d "$dir/wheel"
python3 - "$dir" "$version" <<'PY'
import glob, os, sys, zipfile
d, version = sys.argv[1], sys.argv[2]
whl = glob.glob(os.path.join(d, "wheel", "mujoco-*.whl"))[0]
with zipfile.ZipFile(whl) as z:
    for name in z.namelist():
        if name == f"mujoco/libmujoco.so.{version}":
            with open(os.path.join(d, "lib", f"libmujoco.so.{version}"), "wb") as f:
                f.write(z.read(name))
        elif name.startswith("mujoco/include/") and not name.endswith("/"):
            out = os.path.join(d, "include", name[len("mujoco/include/"):])
            os.makedirs(os.path.dirname(out), exist_ok=True)
            with open(out, "wb") as f:
                f.write(z.read(name))
PY
ln -sf "libmujoco.so.$version" "$dir/lib/libmujoco.so"
rm -rf "$dir/wheel"
echo "$version" > "$dir/VERSION"
