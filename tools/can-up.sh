#!/bin/sh
# Bring a socketcan interface up for rt-ctrl: bitrate, automatic bus-off restart, tx queue.
#
#   sudo tools/can-up.sh [IFACE] [BITRATE] [TXQUEUELEN] [RESTART_MS]
#   sudo tools/can-up.sh can0 1000000 1000 100
#
# BITRATE must equal driver.can.bitrate (rt-ctrl doctor checks it). TXQUEUELEN: the
# kernel's default for CAN is 10 frames; the controller sends SYNC + RPDO every
# period plus its heartbeat, so a bus stall of a few periods fills 10 and send()
# fails with ENOBUFS. RESTART_MS: after bus-off the controller restarts itself after
# this long (0 = stays off until 'ip link set IFACE type can restart'); the drive has
# faulted on its own RPDO deadline by then, so a restart never re-enables torque.
# Make it permanent with a systemd-networkd .network file or /etc/network/interfaces
# (docs/lab.md step 3).
set -eu

IFACE=${1:-can0}
BITRATE=${2:-1000000}
TXQUEUELEN=${3:-1000}
RESTART_MS=${4:-100}

if [ ! -d "/sys/class/net/$IFACE" ]; then
    echo "can-up: no interface $IFACE (is the adapter plugged in and its driver loaded?" >&2
    echo "        ip -details link show; lsmod | grep -i can)" >&2
    exit 1
fi
if [ "$(cat "/sys/class/net/$IFACE/type")" != 280 ]; then
    echo "can-up: $IFACE is not a CAN interface" >&2
    exit 1
fi

ip link set "$IFACE" down
ip link set "$IFACE" type can bitrate "$BITRATE" restart-ms "$RESTART_MS"
ip link set "$IFACE" txqueuelen "$TXQUEUELEN"
ip link set "$IFACE" up
ip -details -statistics link show "$IFACE"
