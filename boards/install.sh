#!/bin/sh
# Install srecal on a board (run as root, from the project folder, after building):
#   sh boards/install.sh BOARD [TARGET_DIR]
# BOARD: x86_64-vehicle-pc | jetson-orin | raspberry-pi-5. TARGET_DIR: where the
# release binary is (default target/release; a cross-build:
# target/aarch64-unknown-linux-gnu/release).
set -eu
board=${1:?"usage: sh boards/install.sh x86_64-vehicle-pc|jetson-orin|raspberry-pi-5 [TARGET_DIR]"}
bin=${2:-target/release}/srecal
here=$(dirname "$0")
[ -f "$here/$board.toml" ] || { echo "no profile $here/$board.toml" >&2; exit 1; }
[ -x "$bin" ] || { echo "no binary $bin: build first (see boards/README.md)" >&2; exit 1; }
install -m 0755 "$bin" /usr/local/bin/srecal
install -d -m 0755 /etc/srecal
[ -f /etc/srecal/srecal.toml ] || install -m 0644 "$here/$board.toml" /etc/srecal/srecal.toml
/usr/local/bin/srecal check-config /etc/srecal/srecal.toml
install -m 0644 "$here/srecal.sysusers" /usr/lib/sysusers.d/srecal.conf
systemd-sysusers
install -m 0644 "$here/99-srecal.rules" /etc/udev/rules.d/99-srecal.rules
udevadm control --reload && udevadm trigger
install -m 0644 "$here/srecal.service" /etc/systemd/system/srecal.service
systemctl daemon-reload
systemctl enable --now srecal.service
systemctl --no-pager status srecal.service || true
