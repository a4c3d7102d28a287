#!/usr/bin/env python3
"""Peer two of the CAN tests (tests/tests/can_canopen_peer.rs): a python `canopen` LocalNode (a CANopen
slave with the example EDS) on python-can's slcan interface, which our master (drivers::canopen)
drives through NMT, SDO uploads and downloads, PDO mapping and SYNC.

Protocol on stdin/stdout with the test: prints "ready" once the node is on the bus (values preset for
the uploads); on "mapped" reads its RPDO configuration from its own dictionary (what our master wrote
by SDO) and subscribes to it, prints "subscribed"; on "dump" prints what it saw as one JSON object
and exits.
"""
import argparse
import json
import sys

import canopen


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--channel", required=True)
    p.add_argument("--eds", required=True)
    p.add_argument("--node", type=int, required=True)
    args = p.parse_args()

    net = canopen.Network()
    net.connect(interface="slcan", channel=args.channel, bitrate=1000000, sleep_after_open=0)
    node = canopen.LocalNode(args.node, args.eds)
    net.add_node(node)
    seen = {"nmt_commands": [], "syncs": 0, "rpdo": []}

    def on_nmt(can_id, data, timestamp):
        if len(data) == 2 and data[1] in (0, args.node):
            seen["nmt_commands"].append(data[0])

    def on_sync(can_id, data, timestamp):
        seen["syncs"] += 1

    net.subscribe(0x000, on_nmt)
    net.subscribe(0x080, on_sync)
    # Values the master uploads: an expedited one and a segmented one.
    node.sdo[0x607A].raw = -4242
    node.sdo[0x2000].raw = "python LocalNode, segmented upload"
    node.nmt.send_command(0x80)  # boot-up, then pre-operational with heartbeats (0x1017)
    print("ready", flush=True)
    try:
        for line in sys.stdin:
            cmd = line.strip()
            if cmd == "mapped":
                node.rpdo.read()
                rpdo = node.rpdo[1]

                def on_rpdo(pdo_map):
                    seen["rpdo"].append({"syncs": seen["syncs"], "values": [v.raw for v in pdo_map]})

                rpdo.add_callback(on_rpdo)
                seen["rpdo_config"] = {
                    "cob_id": rpdo.cob_id,
                    "enabled": rpdo.enabled,
                    "trans_type": rpdo.trans_type,
                    "map": [[v.index, v.subindex, v.length] for v in rpdo],
                }
                print("subscribed", flush=True)
            elif cmd == "dump":
                seen["nmt_state"] = node.nmt.state
                seen["label"] = node.sdo[0x2000].raw
                seen["profile_velocity"] = node.sdo[0x6081].raw
                seen["heartbeat_ms"] = node.sdo[0x1017].raw
                json.dump(seen, sys.stdout)
                print(flush=True)
                break
    finally:
        net.disconnect()


if __name__ == "__main__":
    main()
