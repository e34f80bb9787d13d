"""Cost per frame of the CAN codecs, bus load per rig layout, and SYNC timing jitter.

Run: .venv/bin/python -m bench.codec [--quick]

Prints three tables measured in this run:
1. encode/decode cost per frame: cantools (cached message objects) vs the codecs
   generated from the DBC, and the full receive path (router.dispatch: decode,
   range check, Measurement), median and p99 over batches;
2. worst-case bus load at 1 Mbit/s, 1 kHz, for both layouts (DBC schedule, and
   with the valve status on every SYNC for comparison);
3. SYNC period jitter on python-can's virtual bus: sent from a loop sleeping to
   absolute deadlines (with and without a final spin) vs bus.send_periodic.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import threading
import time
from collections.abc import Callable
from itertools import pairwise

import can

from controllers.types import ValveLayout
from drivers.device_side import DeviceSide
from drivers.devices import Encoder, PressureSensors, SyncProducer, ValveAmplifier
from drivers.protocol import CanProtocol, frame_bits_worst_case, layout_bus_load
from drivers.router import FrameRouter

BATCH = 20


def per_call_ns(fn: Callable[[], object], batches: int) -> tuple[float, float]:
    """(median, p99) of the per-call time in ns, each sample the mean over a batch of BATCH calls."""
    for _ in range(200):
        fn()
    samples = []
    clock = time.perf_counter_ns
    for _ in range(batches):
        t0 = clock()
        for _ in range(BATCH):
            fn()
        samples.append((clock() - t0) / BATCH)
    samples.sort()
    return statistics.median(samples), samples[min(len(samples) - 1, int(0.99 * len(samples)))]


def codec_table(protocol: CanProtocol, batches: int) -> None:
    side = DeviceSide(protocol)
    frames = {
        "SYNC": protocol.message("SYNC", 17),
        "Encoder_Position": side.encoder_position_m(0.123456, 17),
        "Pressures": side.pressures(2.5e5, 4.1e5, 6.0e5, 17),
        "ValveA_Setpoint": protocol.message("ValveA_Setpoint", 1, 3.3e-4, 17),
        "ValveA_Status": side.valve_status(0, 1, 3.2e-4, 17),
    }
    router = FrameRouter(protocol)
    sink: list[can.Message] = []
    router.attach(Encoder(protocol), PressureSensors(protocol), ValveAmplifier(protocol, sink.append, 0))
    print(f"Table 1. Codec cost per frame [us] (median / p99 over batches of {BATCH} calls)")
    header = f"{'message':<18} {'cantools enc':>14} {'generated enc':>14} {'cantools dec':>14} {'generated dec':>14} {'dec ratio':>9} {'dispatch':>14}"
    print(header)
    print("-" * len(header))
    for name, msg in frames.items():
        message = protocol.database.get_message_by_name(name)  # cached once, as a loop would
        codec = protocol.codec(name)
        values = codec.decode_dict(msg.data)
        ordered = tuple(values[s] for s in codec.signal_names)
        data = bytes(msg.data)
        ct_enc = per_call_ns(lambda: message.encode(values), batches)
        gen_enc = per_call_ns(lambda: codec.encode_values(*ordered), batches)
        ct_dec = per_call_ns(lambda: message.decode(data, decode_choices=False), batches)
        gen_dec = per_call_ns(lambda: codec.decode(data), batches)
        dispatch = per_call_ns(lambda: router.dispatch(msg), batches)

        def cell(r: tuple[float, float]) -> str:
            return f"{r[0] / 1e3:6.2f} /{r[1] / 1e3:6.2f}"

        print(f"{name:<18} {cell(ct_enc):>14} {cell(gen_enc):>14} {cell(ct_dec):>14} {cell(gen_dec):>14} "
              f"{ct_dec[0] / gen_dec[0]:8.1f}x {cell(dispatch):>14}")
    print("dispatch = FrameRouter.dispatch: id lookup, DLC check, generated decode, DBC range check, "
          "device handler building its frozen Measurement.\n")


def bus_load_table(protocol: CanProtocol) -> None:
    period = 1e-3
    every_sync = CanProtocol(sync_dividers={"ValveA_Status": 1, "ValveB_Status": 1})
    print(f"Table 2. Worst-case bus load at {protocol.bitrate // 1000} kbit/s, loop at {1 / period:.0f} Hz "
          "(11-bit ids, worst-case stuffing)")
    header = f"{'layout':<16} {'frames/cycle':>12} {'bits/cycle':>10} {'load (DBC)':>10} {'load, valve status every SYNC':>30}"
    print(header)
    print("-" * len(header))
    for layout in ValveLayout:
        frames = protocol.cycle_frames(layout, period)
        bits = sum(frame_bits_worst_case(f.data_bytes) * f.per_cycle for f in frames)
        count = sum(f.per_cycle for f in frames)
        load = layout_bus_load(protocol, layout, period)
        load_every = layout_bus_load(every_sync, layout, period)
        print(f"{layout.value:<16} {count:>12.2f} {bits:>10.1f} {100 * load:>9.1f}% {100 * load_every:>29.1f}%")
    print("schedule per cycle (DBC): " + ", ".join(
        f"{f.name}[{f.data_bytes}B]x{f.per_cycle:g}" for f in protocol.cycle_frames(ValveLayout.TWO_THREE_PORT, period)))
    print("frame bits worst case by data bytes: " + " ".join(f"{n}:{frame_bits_worst_case(n)}" for n in range(9)) + "\n")


def _sleep_until(deadline: float, spin_s: float) -> None:
    remaining = deadline - time.perf_counter()
    if remaining > spin_s:
        time.sleep(remaining - spin_s)
    while time.perf_counter() < deadline:
        pass


def _intervals_us(listener: can.BusABC) -> list[float]:
    stamps = []
    while (msg := listener.recv(0.0)) is not None:
        stamps.append(msg.timestamp)
    return [(b - a) * 1e6 for a, b in pairwise(stamps)]


def _burn_cpu(stop: threading.Event) -> None:
    """Another Python thread holding the GIL, as the logger hand-off or estimator would."""
    x = 0
    while not stop.is_set():
        for i in range(2000):
            x += i


def sync_jitter_table(protocol: CanProtocol, seconds: float) -> None:
    period = 1e-3
    n = int(seconds / period)
    print(f"Table 3. SYNC period on the virtual bus, nominal {period * 1e6:.0f} us, {n} periods each "
          "(interval stats in us)")
    header = f"{'sender':<34} {'load':<12} {'median':>8} {'p1':>8} {'p99':>8} {'max':>8} {'|err|>100us':>11}"
    print(header)
    print("-" * len(header))
    default_switch = sys.getswitchinterval()
    for busy, switch_s in ((False, default_switch), (True, default_switch), (True, 1e-4)):
        sys.setswitchinterval(switch_s)
        load_label = f"{'busy' if busy else 'idle'} {switch_s * 1e3:g}ms"
        for label, method in (("loop, sleep to deadline", "sleep"), ("loop, sleep + 200 us spin", "spin"),
                              ("bus.send_periodic (thread)", "periodic")):
            channel = f"bench-sync-{os.getpid()}-{method}-{busy}"
            bus = can.Bus(interface="virtual", channel=channel)
            listener = can.Bus(interface="virtual", channel=channel)
            stop = threading.Event()
            burner = threading.Thread(target=_burn_cpu, args=(stop,), daemon=True)
            if busy:
                burner.start()
            sync = SyncProducer(protocol, bus.send)
            try:
                if method == "periodic":
                    task = sync.start_periodic(bus, period)
                    time.sleep(seconds)
                    task.stop()
                else:
                    spin = 200e-6 if method == "spin" else 0.0
                    deadline = time.perf_counter()
                    for _ in range(n):
                        deadline += period
                        _sleep_until(deadline, spin)
                        sync.send()
                intervals = sorted(_intervals_us(listener))
            finally:
                stop.set()
                if busy:
                    burner.join()
                bus.shutdown()
                listener.shutdown()
            if len(intervals) < 10:
                print(f"{label:<34} too few frames")
                continue
            q = lambda p: intervals[min(len(intervals) - 1, int(p * len(intervals)))]
            late = sum(abs(i - period * 1e6) > 100 for i in intervals) / len(intervals)
            print(f"{label:<34} {load_label:<12} {statistics.median(intervals):8.1f} {q(0.01):8.1f} "
                  f"{q(0.99):8.1f} {intervals[-1]:8.1f} {100 * late:10.1f}%")
    sys.setswitchinterval(default_switch)
    print("busy: a second Python thread competes for the GIL; 'Nms' is sys.setswitchinterval (default 5 ms).\n"
          "A late SYNC is followed by catch-up SYNCs (absolute deadlines), hence medians near 10 us. On the virtual bus (and udp_multicast, pcan, ...)\n"
          "send_periodic is a Python thread, so it shares the GIL and the scheduler with the loop. On SocketCAN\n"
          "it is the kernel's broadcast manager (hrtimer, the 240-frame counter sequence cycled in the kernel):\n"
          "its jitter does not depend on Python, but the loop must then follow the SYNC it hears instead of\n"
          "its own deadlines. Not measurable here (no SocketCAN in this kernel).\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer samples (a smoke run)")
    args = parser.parse_args()
    protocol = CanProtocol()
    print(f"python {sys.version.split()[0]}, python-can {can.__version__}, {os.cpu_count()} cores\n")
    codec_table(protocol, batches=200 if args.quick else 2000)
    bus_load_table(protocol)
    sync_jitter_table(protocol, seconds=0.3 if args.quick else 2.0)


if __name__ == "__main__":
    main()
