#!/usr/bin/env python3
"""Peer one of the CAN tests (tests/tests/can_canopen_peer.rs): python `canopen` as the master of our
emulated CiA 402 drives (`firmware_stub can-drives`), over python-can's slcan interface on the
emulator's pty.

For each node: the identity object and the device name by SDO (the name is a segmented upload), the
PDO mappings as the drive reports them, NMT start, the CiA 402 state machine to "operation enabled" by
the controlword (CiA 402-2 Table 29), then a profile position move with the set-point handshake
(§12.2). The statusword is decoded here with CiA 402-2 Table 30's masks, independently of the Rust
code. Prints one JSON object on stdout.
"""
import argparse
import json
import sys
import time

import canopen

STATES = [  # (mask, value, name), CiA 402-2 Table 30
    (0x4F, 0x00, "not ready to switch on"),
    (0x4F, 0x40, "switch on disabled"),
    (0x6F, 0x21, "ready to switch on"),
    (0x6F, 0x23, "switched on"),
    (0x6F, 0x27, "operation enabled"),
    (0x6F, 0x07, "quick stop active"),
    (0x4F, 0x0F, "fault reaction active"),
    (0x4F, 0x08, "fault"),
]


def state(sw):
    for mask, value, name in STATES:
        if sw & mask == value:
            return name
    return "unknown 0x%04X" % sw


def wait_status(node, bit, seconds):
    deadline = time.monotonic() + seconds
    while True:
        sw = node.sdo[0x6041].raw
        if sw & bit or time.monotonic() > deadline:
            return sw
        time.sleep(0.005)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--channel", required=True)
    p.add_argument("--eds", required=True)
    p.add_argument("--nodes", required=True, help="comma-separated node ids")
    p.add_argument("--target", type=int, required=True, help="target of node 1; node n moves to n * target")
    args = p.parse_args()

    net = canopen.Network()
    net.connect(interface="slcan", channel=args.channel, bitrate=1000000, sleep_after_open=0)
    out = {"nodes": {}}
    try:
        for n in [int(x) for x in args.nodes.split(",")]:
            node = canopen.RemoteNode(n, args.eds)
            net.add_node(node)
            node.sdo.RESPONSE_TIMEOUT = 2.0
            r = {}
            r["device_type"] = node.sdo[0x1000].raw
            r["identity"] = [node.sdo[0x1018][i].raw for i in range(1, 5)]
            r["device_name"] = node.sdo[0x1008].raw
            node.tpdo.read()
            node.rpdo.read()
            r["tpdo"] = {str(k): [[v.index, v.subindex, v.length] for v in node.tpdo[k]] for k in (1, 2)}
            r["rpdo"] = {str(k): [[v.index, v.subindex, v.length] for v in node.rpdo[k]] for k in (1, 2)}
            node.nmt.state = "OPERATIONAL"
            node.sdo[0x6060].raw = 1  # profile position
            r["mode_display"] = node.sdo[0x6061].raw
            states = [state(node.sdo[0x6041].raw)]
            for cw in (0x06, 0x07, 0x0F):  # shutdown, switch on, enable operation
                node.sdo[0x6040].raw = cw
                states.append(state(node.sdo[0x6041].raw))
            r["states"] = states
            target = n * args.target
            node.sdo[0x6081].raw = 200000
            node.sdo[0x6083].raw = 1000000
            node.sdo[0x6084].raw = 1000000
            node.sdo[0x607A].raw = target
            node.sdo[0x6040].raw = 0x0F | 0x10 | 0x20  # new set-point, change set immediately
            r["acknowledged"] = bool(wait_status(node, 1 << 12, 2.0) & (1 << 12))
            node.sdo[0x6040].raw = 0x0F
            sw = wait_status(node, 1 << 10, 20.0)
            r["target_reached"] = bool(sw & (1 << 10))
            r["target"] = target
            r["position"] = node.sdo[0x6064].raw
            r["final_state"] = state(sw)
            out["nodes"][str(n)] = r
    finally:
        net.disconnect()
    json.dump(out, sys.stdout)
    print()


if __name__ == "__main__":
    main()
