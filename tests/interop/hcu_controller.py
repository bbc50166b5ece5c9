"""A controller under test on the bench: a small HCU in Python (python-can + cantools).

Joins `bench run --realtime --external hcu --socketcand HOST:PORT` through python-can's
socketcand interface, decodes the bench's frames with cantools and the project's DBC, and every
10 ms sends HCU_MotorCmd, HCU_EngineCmd and HCU_DrivelineCmd with valid rolling counters and
CRC-8 SAE J1850 checksums (the DBC's rule: poly 0x1D, init 0xFF, xorout 0xFF over id low byte,
id high byte, data bytes 0..6, result in byte 7).

Strategy (electric drive only): Urban gear, sun brake engaged, clutch and ring brake released,
engine stopped; motor torque = accelerator x 240 Nm, cut so that the DC power stays inside the
BMS's discharge limit (DCL x pack voltage); the brake pedal goes to the friction brake. The MCU
current limits sent are the BMS's DCL and CCL. The motor enable waits for BMS_State's
ContactorState Closed (not Welded: a contactor the BMS could not open), as a real HCU's
high-voltage ready does: an inverter enabled during the precharge draws its controller loss
through the precharge resistor, the link does not reach the BMS's 95 % and the BMS ends the
precharge in Fault.

Usage: hcu_controller.py HOST PORT DBC LOG_CSV [--duration S] [--stop-after S]
  --duration S    quit after S seconds (default 40) or 3 s after the bench went quiet
  --stop-after S  stop sending commands S seconds after the first frame from the bench (the
                  MCU's watchdog must then take the torque to zero); keep listening
LOG_CSV gets one row per 10 ms step: time since the first bench frame, pedals, speed, DCL, CCL,
pack voltage, motor speed, the torque commanded, whether commands were sent.
Exit 0 on success, 3 when python-can or cantools is missing, 1 otherwise.
"""
import argparse
import sys
import time

try:
    import can
    import cantools
except ImportError as e:
    print(f"{e}: run .ci/setup", file=sys.stderr)
    sys.exit(3)

T_MAX_NM = 240.0
FRICTION_MAX_NM = 12000.0
PERIOD_S = 0.010
URBAN = 2


def crc8_j1850(data: bytes) -> int:
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def seal(frame_id: int, data: bytearray) -> bytearray:
    data[7] = crc8_j1850(bytes([frame_id & 0xFF, (frame_id >> 8) & 0xFF]) + bytes(data[:7]))
    return data


CONTACTOR_CLOSED = (2,)


def send_commands(bus, frame, torque: float, state: dict) -> None:
    """The three HCU commands of one 10 ms step."""
    hv_ready = state["contactor"] in CONTACTOR_CLOSED
    bus.send(frame("HCU_MotorCmd", {
        "MotorTorqueCmd": round(torque, 1) if hv_ready else 0.0,
        "MotorEnableCmd": 1 if hv_ready else 0,
        "MotorDirectionCmd": 1,
        "McuDischargeCurrentLimit": min(state["dcl"], 400.0),
        "McuChargeCurrentLimit": min(state["ccl"], 400.0),
    }))
    bus.send(frame("HCU_EngineCmd", {"EngineTorqueReq": 0, "EngineStartStopReq": 2}))
    bus.send(frame("HCU_DrivelineCmd", {
        "GearCmd": URBAN,
        "ClutchEngageCmd": 0,
        "SunBrakeEngageCmd": 1,
        "RingBrakeEngageCmd": 0,
        "FrictionBrakeTorqueCmd": round(state["brake"] * FRICTION_MAX_NM, 1),
        "ClutchTorqueLimitCmd": 0,
    }))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("host")
    ap.add_argument("port", type=int)
    ap.add_argument("dbc")
    ap.add_argument("log")
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--stop-after", type=float, default=None)
    a = ap.parse_args()

    assert crc8_j1850(b"123456789") == 0x4B, "CRC-8 SAE J1850 check value"
    db = cantools.database.load_file(a.dbc)
    msgs = {m.name: m for m in db.messages}
    by_id = {m.frame_id: m for m in db.messages}
    counters = {"HCU_MotorCmd": 0, "HCU_EngineCmd": 0, "HCU_DrivelineCmd": 0}

    def frame(name: str, signals: dict) -> can.Message:
        m = msgs[name]
        full = {s.name: 0 for s in m.signals}
        full.update(signals)
        full["RollingCounter"] = counters[name]
        full["Checksum"] = 0
        data = seal(m.frame_id, bytearray(m.encode(full, scaling=True, strict=False)))
        counters[name] = (counters[name] + 1) % 16
        return can.Message(arbitration_id=m.frame_id, is_extended_id=False, data=data)

    state = {
        "accel": 0.0, "brake": 0.0, "speed": 0.0, "dcl": 0.0, "ccl": 0.0,
        "volt": 300.0, "motor_rpm": 0.0, "contactor": 0,
    }
    bus = can.Bus(interface="socketcand", host=a.host, port=a.port, channel="can0")
    log = open(a.log, "w")
    log.write("t_s,accel,brake,speed_kmh,dcl_a,ccl_a,pack_v,motor_rpm,torque_cmd_nm,sending\n")
    t_start = time.monotonic()
    t_first = None
    last_rx = time.monotonic()
    next_step = time.monotonic()
    steps = 0
    rx = 0
    try:
        while True:
            now = time.monotonic()
            if now - t_start > a.duration:
                break
            if t_first is not None and now - last_rx > 3.0:
                print("bench went quiet: done")
                break
            # Everything received so far.
            while True:
                msg = bus.recv(timeout=0.0)
                if msg is None:
                    break
                if msg.is_error_frame:
                    continue
                rx += 1
                last_rx = time.monotonic()
                if t_first is None:
                    t_first = last_rx
                m = by_id.get(msg.arbitration_id)
                if m is None or len(msg.data) < m.length:
                    continue
                d = m.decode(bytes(msg.data), decode_choices=False)
                if m.name == "PLANT_Vehicle":
                    state["accel"] = d["AccelPedalPos"] / 100.0
                    state["brake"] = d["BrakePedalPos"] / 100.0
                    state["speed"] = d["VehicleSpeed"]
                elif m.name == "BMS_Limits":
                    state["dcl"] = d["DischargeCurrentLimit"]
                    state["ccl"] = d["ChargeCurrentLimit"]
                elif m.name == "BMS_State":
                    state["volt"] = d["PackVoltage"]
                    state["contactor"] = int(d["ContactorState"])
                elif m.name == "MCU_Status":
                    state["motor_rpm"] = d["MotorSpeed"]
            if now < next_step:
                time.sleep(min(next_step - now, 0.002))
                continue
            next_step += PERIOD_S
            if now - next_step > 0.1:
                next_step = now + PERIOD_S
            t = 0.0 if t_first is None else now - t_first
            sending = a.stop_after is None or t_first is None or t < a.stop_after
            # Electric drive: torque from the accelerator, inside the BMS's discharge power.
            torque = state["accel"] * T_MAX_NM
            omega = abs(state["motor_rpm"]) * 3.141592653589793 / 30.0
            p_max = 0.9 * state["dcl"] * state["volt"]
            if omega > 10.0:
                torque = min(torque, p_max / omega)
            if state["dcl"] <= 0.0:
                torque = 0.0
            torque = max(0.0, min(torque, T_MAX_NM))
            if sending:
                try:
                    send_commands(bus, frame, torque, state)
                except (OSError, can.CanError):
                    print("the bench closed the connection: done")
                    break
            steps += 1
            log.write(
                f"{t:.3f},{state['accel']:.4f},{state['brake']:.4f},{state['speed']:.3f},"
                f"{state['dcl']:.1f},{state['ccl']:.1f},{state['volt']:.2f},"
                f"{state['motor_rpm']:.1f},{torque if sending else 0.0:.2f},{int(sending)}\n"
            )
    finally:
        log.close()
        bus.shutdown()
    print(f"steps {steps}, frames received {rx}")
    if rx == 0:
        print("no frame from the bench", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
