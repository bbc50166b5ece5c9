"""Issue 6 interop: python-can's socketcand interface against the bench's socketcand server.

Usage: socketcand_client.py HOST PORT
Receives 0x123 DE AD BE EF (sent by the bench), then sends extended 0x1BADC0DE 01 02 03 back.
Exit 0 on success, 3 when python-can is missing, 1 otherwise.
"""
import sys

try:
    import can
except ImportError:
    print("python-can is not installed: run .ci/setup", file=sys.stderr)
    sys.exit(3)


def main() -> int:
    host, port = sys.argv[1], int(sys.argv[2])
    bus = can.Bus(interface="socketcand", host=host, port=port, channel="can0")
    try:
        for _ in range(200):
            msg = bus.recv(timeout=5.0)
            if msg is None:
                print("no frame from the bench within 5 s", file=sys.stderr)
                return 1
            if msg.arbitration_id == 0x123 and not msg.is_extended_id:
                if bytes(msg.data) != b"\xde\xad\xbe\xef":
                    print(f"bad data {msg}", file=sys.stderr)
                    return 1
                print(f"received from bench: {msg}")
                break
        else:
            print("frame 0x123 never came", file=sys.stderr)
            return 1
        bus.send(can.Message(arbitration_id=0x1BADC0DE, is_extended_id=True, data=[1, 2, 3]))
        print("sent 1BADC0DE#010203")
        return 0
    finally:
        bus.shutdown()


if __name__ == "__main__":
    sys.exit(main())
