#!/usr/bin/env bash
# Run the README's two commands on Debian 13 (trixie) in a debootstrap chroot, from a clean
# clone of this checkout's HEAD. Needs root and Debian's package mirror; the host's pip
# configuration, local wheels and CA certificates are carried into the chroot.
# Usage: sudo bash scripts/check-debian13.sh [CHROOT_DIR]   (default: /srv/trixie)
set -euo pipefail
cd "$(dirname "$0")/.."
R=${1:-/srv/trixie}
MIRROR=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
log() { echo "[debian13] $*" >&2; }

bash scripts/apt-install.sh debootstrap
if [ ! -x "$R/usr/bin/apt-get" ]; then
  log "debootstrap trixie into $R"
  debootstrap --variant=minbase --include=ca-certificates,git trixie "$R" "$MIRROR"
fi
cp /etc/resolv.conf "$R/etc/resolv.conf"
cp /etc/ssl/certs/ca-certificates.crt "$R/etc/ssl/certs/ca-certificates.crt"
for f in /etc/pip.conf /root/.config/pip/pip.conf; do
  [ -f "$f" ] && mkdir -p "$R$(dirname "$f")" && cp "$f" "$R$f"
done
[ -d /etc/xdg/pip ] && mkdir -p "$R/etc/xdg/pip" && cp -r /etc/xdg/pip/. "$R/etc/xdg/pip/"
mounts=(proc sys dev dev/pts)
for d in /opt/pypi /opt/pypi-more /opt/wheels "$(cd .. && pwd)/shared"; do
  [ -d "$d" ] && mounts+=("${d#/}")
done
cleanup() { for ((i=${#mounts[@]}-1; i>=0; i--)); do umount "$R/${mounts[$i]}" 2>/dev/null || true; done; }
trap cleanup EXIT
for d in "${mounts[@]}"; do
  mkdir -p "$R/$d"
  mountpoint -q "$R/$d" || mount --bind "/$d" "$R/$d"
done
SRC=$(pwd)
DEST="/work/$(basename "$SRC")"
rm -rf "${R:?}$DEST"
mkdir -p "$R/work"
git clone -q "$SRC" "$R$DEST"
log "clean clone of $(git rev-parse --short HEAD) in $R$DEST; running scripts/test.sh and scripts/demo.sh"
chroot "$R" env -i HOME=/root PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
  LANG=C.UTF-8 PIP_FIND_LINKS=/opt/wheels PIP_CERT=/etc/ssl/certs/ca-certificates.crt \
  PIP_DEFAULT_TIMEOUT=180 PIP_DISABLE_PIP_VERSION_CHECK=1 \
  bash -c "cd $DEST && bash scripts/test.sh && bash scripts/demo.sh"
log "Debian 13: both commands passed"
