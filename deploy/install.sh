#!/usr/bin/env bash
# Install holofc on the vehicle's computer: user, virtual environment, systemd
# unit, udev rule, configuration. Idempotent: run it again after an update;
# files already identical are left alone, and configuration files that exist
# are never overwritten (local edits survive).
#
#   sudo deploy/install.sh             # install and enable (does not start)
#   deploy/install.sh --dry-run        # print what would be done, change nothing
#   deploy/install.sh --root DIR       # only stage the files under DIR (packaging, tests)
#   sudo deploy/install.sh --start     # also (re)start the service
#   deploy/install.sh --prefix /srv/holofc  # venv and docs there; the unit says so too
set -euo pipefail

SRC="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PREFIX=/opt/holofc
ROOT=""
DRY_RUN=0
START=0
SVC_USER=holofc

usage() {
    sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//'
    echo "options: --dry-run  --root DIR  --prefix DIR (default $PREFIX)  --start  -h|--help"
}

while [ $# -gt 0 ]; do
    case "$1" in
        --dry-run) DRY_RUN=1 ;;
        --root) ROOT="${2:?--root needs a directory}"; shift ;;
        --prefix) PREFIX="${2:?--prefix needs a directory}"; shift
                  case "$PREFIX" in
                      /*) PREFIX="${PREFIX%/}" ;;
                      *) echo "install.sh: --prefix must be an absolute path, got '$PREFIX'" >&2
                         exit 2 ;;
                  esac
                  case "$PREFIX" in *'#'*|*' '*)
                      echo "install.sh: --prefix must not contain '#' or spaces" >&2; exit 2 ;;
                  esac ;;
        --start) START=1 ;;
        -h|--help) usage; exit 0 ;;
        *) echo "install.sh: unknown option '$1'" >&2; usage >&2; exit 2 ;;
    esac
    shift
done

if [ -n "$ROOT" ]; then
    ROOT="$(mkdir -p "$ROOT" && cd "$ROOT" && pwd)"
fi
if [ "$DRY_RUN" = 0 ] && [ -z "$ROOT" ] && [ "$(id -u)" != 0 ]; then
    echo "install.sh: run as root (or with --dry-run / --root DIR)" >&2
    exit 1
fi

say() { echo "$*"; }

# Run a command, or only print it with --dry-run.
run() {
    if [ "$DRY_RUN" = 1 ]; then
        say "would run: $*"
    else
        say "run: $*"
        "$@"
    fi
}

# System-wide actions (users, pip, systemctl, udevadm) are skipped when staging.
system() {
    if [ -n "$ROOT" ]; then
        say "skip (--root): $*"
    else
        run "$@"
    fi
}

# install_file SRC DEST MODE [keep]: copy SRC to DEST unless identical; with
# "keep", an existing DEST is left as it is (configuration).
install_file() {
    local src="$1" dest="$ROOT$2" mode="$3" keep="${4:-}"
    if [ -e "$dest" ]; then
        if [ "$keep" = keep ]; then
            say "keep: $2 (exists, not overwritten)"
            return
        fi
        if cmp -s "$src" "$dest"; then
            say "unchanged: $2"
            return
        fi
    fi
    run install -D -m "$mode" "$src" "$dest"
}

install_dir() {
    local dir="$ROOT$1" mode="$2" owner="${3:-}"
    if [ -d "$dir" ]; then
        say "exists: $1/"
    else
        run install -d -m "$mode" "$dir"
    fi
    if [ -n "$owner" ] && [ -z "$ROOT" ]; then
        run chown "$owner" "$dir"
    fi
}

say "== holofc from $SRC into ${ROOT:-/} (prefix $PREFIX)$([ "$DRY_RUN" = 1 ] && echo ', dry run')"

say "-- user $SVC_USER"
if [ -n "$ROOT" ]; then
    say "skip (--root): user and groups"
else
    if getent group dialout >/dev/null; then
        say "exists: group dialout"
    else
        run groupadd --system dialout
    fi
    if getent passwd "$SVC_USER" >/dev/null; then
        say "exists: user $SVC_USER"
    else
        run useradd --system --user-group --home-dir /var/lib/holofc --no-create-home \
            --shell /usr/sbin/nologin --comment "holofc flight control" "$SVC_USER"
    fi
    if id -nG "$SVC_USER" 2>/dev/null | tr ' ' '\n' | grep -qx dialout; then
        say "exists: $SVC_USER in dialout"
    else
        run usermod --append --groups dialout "$SVC_USER"
    fi
fi

say "-- virtual environment $PREFIX/venv"
if [ -x "$ROOT$PREFIX/venv/bin/python" ]; then
    say "exists: $PREFIX/venv"
else
    system python3 -m venv "$PREFIX/venv"
fi
# pip itself skips what is already at the wanted version.
system "$PREFIX/venv/bin/pip" install --quiet --upgrade "$SRC"

say "-- files"
# The unit names the prefix (ExecStart, Documentation): rendered for this one.
UNIT_SRC="$SRC/deploy/holofc.service"
if [ "$PREFIX" != /opt/holofc ]; then
    UNIT_SRC="$(mktemp)"
    trap 'rm -f "$UNIT_SRC"' EXIT
    sed "s#/opt/holofc/#$PREFIX/#g" "$SRC/deploy/holofc.service" > "$UNIT_SRC"
fi
install_file "$UNIT_SRC" /etc/systemd/system/holofc.service 0644
install_file "$SRC/deploy/99-holofc-serial.rules" /etc/udev/rules.d/99-holofc-serial.rules 0644
install_file "$SRC/deploy/README.md" "$PREFIX/deploy/README.md" 0644
install_dir /etc/holofc 0750 "root:$SVC_USER"
install_dir /etc/holofc/tls 0750 "root:$SVC_USER"
install_file "$SRC/deploy/holofc.toml" /etc/holofc/holofc.toml 0640 keep
install_file "$SRC/deploy/zenoh-onboard.json5" /etc/holofc/zenoh-onboard.json5 0640 keep
install_file "$SRC/holofc/data/default.toml" /etc/holofc/params.toml 0640 keep
if [ -z "$ROOT" ]; then
    for f in holofc.toml zenoh-onboard.json5 params.toml; do
        run chown "root:$SVC_USER" "/etc/holofc/$f"
    done
fi

say "-- systemd and udev"
if [ -z "$ROOT" ] && ! command -v systemctl >/dev/null; then
    say "skip: no systemctl here"
else
    system systemctl daemon-reload
    system systemctl enable holofc.service
    if [ "$START" = 1 ]; then
        system systemctl restart holofc.service
    fi
fi
if [ -z "$ROOT" ] && ! command -v udevadm >/dev/null; then
    say "skip: no udevadm here"
else
    system udevadm control --reload-rules
    # Applies the latency timer and the symlinks to adapters already plugged in.
    system udevadm trigger --action=add --subsystem-match=usb-serial --subsystem-match=tty
fi

say "== done. TLS: put ca.pem, vehicle.pem, vehicle-key.pem in /etc/holofc/tls (deploy/README.md)"
