#!/usr/bin/env bash
# Installs a1legd on the robot PC: binaries, the configuration in /etc/a1legd, assets,
# documentation and the systemd unit. Idempotent: a second run changes nothing, and an
# existing /etc/a1legd/a1legd.toml is never overwritten (a differing shipped version is put
# next to it as a1legd.toml.new).
#
#   cargo build --release -p a1legd -p a1leg -p mock-motor
#   sudo deploy/install.sh                       # into /usr/local, creates user a1legd
#   deploy/install.sh --dry-run                  # show what would change, change nothing
#   DESTDIR=/tmp/stage deploy/install.sh         # staged install (packaging, CI)
#
# Options:
#   --prefix DIR    installation prefix (default /usr/local)
#   --bin-dir DIR   where the built binaries are (default <repo>/target/release)
#   --dry-run       print the actions, write nothing
#   -h, --help      this text
# Environment: DESTDIR is prepended to every installed path; with DESTDIR set no user is
# created, nothing is chowned and systemd is not told.
set -euo pipefail

repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
prefix=/usr/local
bin_dir="$repo/target/release"
dry_run=0
destdir=${DESTDIR:-}

usage() { sed -n '2,20p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }
die() { echo "install.sh: $*" >&2; exit 1; }

while [ $# -gt 0 ]; do
  case "$1" in
    --prefix) [ $# -ge 2 ] || die "--prefix needs a directory"; prefix=$2; shift 2 ;;
    --prefix=*) prefix=${1#--prefix=}; shift ;;
    --bin-dir) [ $# -ge 2 ] || die "--bin-dir needs a directory"; bin_dir=$2; shift 2 ;;
    --bin-dir=*) bin_dir=${1#--bin-dir=}; shift ;;
    --dry-run|-n) dry_run=1; shift ;;
    -h|--help) usage; exit 0 ;;
    *) die "unknown argument '$1' (expected --prefix DIR, --bin-dir DIR, --dry-run or --help)" ;;
  esac
done

case "$prefix" in /*) ;; *) die "--prefix must be an absolute path, got '$prefix'" ;; esac
if [ -n "$destdir" ]; then
  case "$destdir" in /*) ;; *) die "DESTDIR must be an absolute path, got '$destdir'" ;; esac
  destdir=${destdir%/}
fi

binaries=(a1legd a1leg mock-motor)
for b in "${binaries[@]}"; do
  [ -x "$bin_dir/$b" ] || die "binary '$bin_dir/$b' not found or not executable (run 'cargo build --release -p a1legd -p a1leg -p mock-motor' first, or pass --bin-dir)"
done
# The last-gasp tests' stall injection lives in a test binary (a1legd-stalling) that no build
# of a1legd includes; a binary that reads its variables is not the daemon: never install it.
if grep -qa A1LEGD_STALL_AFTER_TICKS "$bin_dir/a1legd"; then
  die "'$bin_dir/a1legd' reads the stall-injection variables of the tests: it is not the daemon; build it with 'cargo build --release -p a1legd -p a1leg -p mock-motor'"
fi
[ -f "$repo/config/robot.toml" ] || die "'$repo/config/robot.toml' not found"
[ -f "$repo/deploy/a1legd.service" ] || die "'$repo/deploy/a1legd.service' not found"

sysconfdir=/etc/a1legd
unitdir=/etc/systemd/system
datadir="$prefix/share/a1legd"
docdir="$prefix/share/doc/a1legd"
statedir=/var/lib/a1legd
recordings="$statedir/recordings"

changed=0
declare -A planned_dirs=()
say() { if [ "$dry_run" = 1 ]; then echo "would $*"; else echo "$*"; fi; }

# make_dir PATH MODE: creates DESTDIR/PATH if missing.
make_dir() {
  local target="$destdir$1"
  if [ ! -d "$target" ] && [ -z "${planned_dirs[$target]:-}" ]; then
    planned_dirs[$target]=1
    say "create $target/"
    changed=1
    [ "$dry_run" = 1 ] || install -d -m "$2" "$target"
  fi
}

# put_file SRC DEST MODE: installs SRC as DESTDIR/DEST unless identical content and mode.
put_file() {
  local src=$1 target="$destdir$2" mode=$3
  if [ -f "$target" ] && cmp -s "$src" "$target" && [ "$(stat -c %a "$target")" = "${mode#0}" ]; then
    return 0
  fi
  make_dir "$(dirname "$2")" 0755
  say "install $target"
  changed=1
  [ "$dry_run" = 1 ] || install -m "$mode" "$src" "$target"
}

# put_tree SRC_DIR DEST_DIR: put_file for every file below SRC_DIR (mode 0644).
put_tree() {
  local src_dir=$1 dest_dir=$2 f rel
  while IFS= read -r -d '' f; do
    rel=${f#"$src_dir"/}
    put_file "$f" "$dest_dir/$rel" 0644
  done < <(find "$src_dir" -type f -print0 | sort -z)
}

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

# Binaries.
for b in "${binaries[@]}"; do
  put_file "$bin_dir/$b" "$prefix/bin/$b" 0755
done

# Assets (URDFs, parameter sets) and the shipped example configurations.
put_tree "$repo/assets" "$datadir/assets"
put_tree "$repo/config" "$datadir/config"

# Documentation.
for d in operator-guide.md host-setup.md; do
  [ -f "$repo/docs/$d" ] && put_file "$repo/docs/$d" "$docdir/$d" 0644
done

# Configuration: never overwrite the operator's file.
make_dir "$sysconfdir" 0755
config="$sysconfdir/a1legd.toml"
if [ -f "$destdir$config" ]; then
  if ! cmp -s "$repo/config/robot.toml" "$destdir$config"; then
    if ! cmp -s "$repo/config/robot.toml" "$destdir$config.new" 2>/dev/null; then
      echo "keeping $destdir$config (it differs from the shipped config/robot.toml)"
    fi
    put_file "$repo/config/robot.toml" "$config.new" 0644
  fi
else
  put_file "$repo/config/robot.toml" "$config" 0644
fi

# The unit, pointing at the installed binary and documentation.
sed -e "s|/usr/local/bin/a1legd|$prefix/bin/a1legd|g" \
    -e "s|/usr/local/share/doc/a1legd|$docdir|g" \
    "$repo/deploy/a1legd.service" > "$tmp/a1legd.service"
unit_before=$changed
changed=0
put_file "$tmp/a1legd.service" "$unitdir/a1legd.service" 0644
unit_changed=$changed
changed=$((unit_before | changed))

# The daemon's user and the recordings directory (systemd's StateDirectory= creates it too;
# it is made here for runs outside systemd).
if [ -z "$destdir" ]; then
  if ! id -u a1legd >/dev/null 2>&1; then
    say "create system user a1legd"
    changed=1
    if [ "$dry_run" = 0 ]; then
      [ "$(id -u)" -eq 0 ] || die "creating user a1legd needs root (run with sudo, or set DESTDIR for a staged install)"
      nologin=$(command -v nologin || echo /usr/sbin/nologin)
      useradd --system --user-group --home-dir "$statedir" --no-create-home \
        --shell "$nologin" --comment "A1 leg daemon" a1legd
    fi
  fi
fi
make_dir "$statedir" 0755
make_dir "$recordings" 0750
if [ -z "$destdir" ] && [ "$dry_run" = 0 ] && id -u a1legd >/dev/null 2>&1; then
  if [ "$(stat -c %U "$recordings")" != a1legd ]; then
    say "chown a1legd:a1legd $recordings"
    changed=1
    chown a1legd:a1legd "$recordings"
  fi
fi

if [ -z "$destdir" ] && [ "$dry_run" = 0 ] && [ "$unit_changed" = 1 ] && [ -d /run/systemd/system ]; then
  say "systemctl daemon-reload"
  systemctl daemon-reload
fi

if [ "$changed" = 0 ]; then
  echo "nothing to do: ${destdir:-/} is up to date"
elif [ "$dry_run" = 1 ]; then
  echo "dry run: nothing was written"
else
  echo "done. Next: edit $config, then 'systemctl enable --now a1legd' and 'a1leg status'"
fi
