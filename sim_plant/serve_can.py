"""Serve a simulated device as a CAN node on any python-can interface.

The node is the runtime's CAN driver configuration seen from the other end: the runtime's
outputs are frames this node *receives* (actuators), its inputs frames this node *sends*
(sensors). Both ends encode and decode through :class:`drivers.can.CanDriver` built from the same
signal layout (:func:`mirror_config`: inputs and outputs swapped, scaling and staleness removed,
cyclic transmission), so ids, bit positions, byte orders and factors agree by construction;
the node uses the driver's public hooks for a layer (``receive_in_caller``, ``recv``,
``accept``, ``send_frame``, ``last_frame_hook``), the same ones the runtime's lockstep layer
uses.
Values are raw: the DBC/inline physical value of the signal, before the runtime's ``scaling``.

Modes
-----
* **lockstep** (the driver config has ``lockstep``; protocol in :mod:`drivers.lockstep`): the
  node receives on a thread of its own (no python-can ``Notifier``) and handles the ticks
  there, after it has decoded the frame that carries them: ``tick n`` of the current state
  advances the plant with the actuator values received
  so far, then the node sends every sensor frame and the ack (protocol version 1: an ack frame
  after the sensor frames; version 2, ``embed: true``: a trailer in the last sensor frame); any
  other tick (a duplicate, a sync request) republishes the current state without advancing. At
  start the node publishes state 0 once.
* **real time** (no ``lockstep``): a thread advances the device with the wall clock every
  ``realtime_step`` s and sends the sensor frames after each step.

A sensor without a value (``None``) keeps its last value in the frame (a frozen transmitter);
sensor and actuator faults belong to the device (:mod:`sim_plant.faults`).

Transport faults
----------------
After every advance the node asks the device for its active faults
(``device.transport_faults("can")``, :mod:`sim_plant.faults`; a device without the method has
none) and applies them to the *sensor frames* it sends:

* ``frames_stop`` (and ``server_down``, which for a CAN node means the same): no sensor frame
  is sent; the runtime's values age and turn ``STALE`` after their ``max_age`` (``NO_DATA`` if
  none ever came);
* ``frames_delay`` (``delay`` s): every sensor frame leaves ``delay`` s after it was due, in
  order (real time: wall-clock s, resolution ``realtime_step``; lockstep: with
  ``d = ceil(delay / period)``, the frames of state ``n`` arrive with state ``n + d``, so the
  runtime's read at scan ``k`` sees the plant at ``t_(k-d)``; nothing new arrives in the first
  ``d`` states of the fault, and when it ends the frames still in flight are dropped, overtaken
  by the current ones).

* ``wrong_dlc`` (``dlc`` bytes, default 4): every sensor frame is cut to ``dlc`` bytes (the
  runtime reads ``BAD``/``WRONG_DLC``);
* ``remote_frames``: before each publication, a remote (RTR) frame on the id of every sensor
  frame (DLC as the data frame's), as a node asking for the frames would send; the data frames
  go on (the runtime counts and ignores the remote ones: nothing changes);
* ``bus_off``: the controller's report of a bus that went down: an error frame
  ``CAN_ERR_BUSOFF`` when the fault starts, no sensor frame while it lasts, an error frame
  ``CAN_ERR_RESTARTED`` when it ends (on a real bus the runtime's own controller raises these;
  here the node sends them on the shared bus). Counted in ``error_frames``.

In lockstep the tick/ack exchange itself is never faulted (it is the simulation's machinery, not
the device's): the ack still goes out (as an ack frame when no sensor frame carries it), so the
simulated time runs on and a fault with a ``duration`` ends on the device's schedule.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from collections.abc import Mapping
from typing import Any

from drivers.base import Raw
import can

from drivers.can import CAN_ERR_BUSOFF, CAN_ERR_RESTARTED, CanDriver
from drivers.lockstep import (
    KIND_ACK,
    TICK_ADVANCE,
    CanLockstep,
    LockstepPlant,
    check_fd,
    decode_tick,
    encode_ack,
    split_trailer,
    trailer_packers,
)
from drivers.quality import Reason
from drivers.scaling import IDENTITY

__all__ = ["CanPlantNode", "mirror_config"]

log = logging.getLogger("sim_plant.can")

_BUS_KEYS = ("interface", "channel", "bitrate", "bus_options", "dbc")
_DEVICE_SIDE_DROP = ("scaling", "max_age", "safe_value", "on_stop", "unit")
_SILENT = ("frames_stop", "server_down", "bus_off")


def mirror_config(driver_config: Mapping[str, Any]) -> dict[str, Any]:
    """The device's view of the runtime's CAN driver config: the runtime's outputs become
    inputs, its inputs outputs; scaling, staleness and safe values (runtime concerns) are
    dropped; transmission is cyclic (every publish sends every sensor frame)."""
    def strip(p: Mapping[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in p.items() if k not in _DEVICE_SIDE_DROP}

    cfg = {k: driver_config[k] for k in _BUS_KEYS if k in driver_config}
    cfg["inputs"] = [strip(p) for p in driver_config.get("outputs", ())]
    cfg["outputs"] = [strip(p) for p in driver_config.get("inputs", ())]
    cfg["tx_mode"] = "cyclic"
    return cfg


class CanPlantNode:
    """A device behind a CAN node laid out as ``driver_config`` describes.

    Args:
        device: the simulated device (``advance_to``, ``read``, ``write``; raw values;
            optionally ``transport_faults``).
        driver_config: the runtime's CAN driver config (``interface``, ``channel``, ``dbc``,
            ``inputs``, ``outputs``, optional ``lockstep``).
        interface, channel, bus_options: override the config's bus (e.g. the ``virtual``
            interface in-process).
        realtime_step: s, wall-clock period of the real-time thread.

    Counters: ``publishes`` (sensor publications, sent or suppressed by a fault),
    ``suppressed`` (publications a ``frames_stop``/``server_down`` fault kept off the bus),
    ``delayed`` (publications sent late by ``frames_delay``), ``ack_frames`` (acks sent as
    frames of their own: all of them in version 1), ``bad_ticks``, ``remote_frames`` and
    ``error_frames`` (sent for ``remote_frames`` and ``bus_off`` faults).
    """

    def __init__(self, device: Any, driver_config: Mapping[str, Any], *, interface: str | None = None,
                 channel: str | int | None = None, bus_options: Mapping[str, Any] | None = None,
                 realtime_step: float = 0.01):
        if not (realtime_step > 0 and math.isfinite(realtime_step)):
            raise ValueError(f"realtime_step must be > 0 s, got {realtime_step!r}")
        cfg = mirror_config(driver_config)
        if interface is not None:
            cfg["interface"] = interface
        if channel is not None:
            cfg["channel"] = channel
        if bus_options is not None:
            cfg["bus_options"] = dict(bus_options)
        ls = driver_config.get("lockstep")
        self.lockstep = CanLockstep.from_config(ls) if ls is not None else None
        #: the node's frames: a CAN driver on the mirrored layout
        self.node = CanDriver(name="sim-plant", **cfg)
        self.device = device
        self.sensors = list(self.node.outputs)
        self.plant = (LockstepPlant(device, self.lockstep.period, self.sensors)
                      if self.lockstep is not None else None)
        # lockstep: the node receives in a loop of its own (_receive), not through a python-can
        # Notifier (one layer and a lock fewer per frame); real time keeps the notifier
        self.node.receive_in_caller = self.lockstep is not None
        self._ack_out: int | None = None  # version 2: the ack to embed in the next publish
        self._rx_lengths: dict[tuple[int, bool], int] = {}  # version 2: where a trailer starts
        if self.lockstep is not None and self.lockstep.embed:
            check_fd(self.node)
            self._rx_lengths = self.node.received_frames
            self._packers = trailer_packers(self.node.sent_frames.values())
            self.node.last_frame_hook = self._ack_trailer
        self._rx_thread: threading.Thread | None = None
        self.realtime_step = float(realtime_step)
        self._faults = getattr(device, "transport_faults", None)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()  # one tick at a time (receive thread vs. start)
        # frames_delay: lockstep, the sensor values of the last states (newest last);
        # real time, (wall-clock due time, values) in sending order
        self._history: collections.deque[dict[str, float]] = collections.deque()
        self._late: collections.deque[tuple[float, dict[str, float]]] = collections.deque()
        self._lag = 0  # lockstep: the current delay in states
        self.publishes = 0
        self.suppressed = 0
        self.delayed = 0
        self.ack_frames = 0
        self.bad_ticks = 0
        self.remote_frames = 0
        self.error_frames = 0
        self._bus_off = False  # a bus_off fault is active (its error frame was sent)

    # ---- lifecycle -----------------------------------------------------------------------
    def start(self) -> CanPlantNode:
        """Open the bus, bring the plant to its initial state and publish it; in real-time mode
        start the stepping thread."""
        self.node.open()
        with self._lock:
            if self.plant is not None:
                self.plant.start()
            else:
                self.device.advance_to(0.0)
            self._publish()
        self._stop.clear()
        if self.plant is None:
            self._thread = threading.Thread(target=self._realtime, name="can-plant", daemon=True)
            self._thread.start()
        else:
            self._rx_thread = threading.Thread(target=self._receive, name="can-plant-rx", daemon=True)
            self._rx_thread.start()
        log.info("can: node on %s (%s)", self.node.name,
                 f"lockstep v{self.lockstep.version}" if self.lockstep is not None else "real time")
        return self

    def stop(self) -> None:
        self._stop.set()
        for t in (self._thread, self._rx_thread):
            if t is not None:
                t.join(2.0)
        self._thread = self._rx_thread = None
        self.node.close()

    def __enter__(self) -> CanPlantNode:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ---- exchange --------------------------------------------------------------------------
    def _actuators(self) -> dict[str, float]:
        """The actuator values received (raw; signals never received, faulty or not finite are
        left out, so the device keeps its values for them)."""
        latest = self.node.latest
        return {n: r.value for n in self.node.inputs
                if type(r := latest.get(n)) is Raw and r.value - r.value == 0.0}

    def _active_faults(self) -> tuple[bool, float]:
        """``(silent, delay s)`` from the device's active CAN transport faults; the frame
        faults (``wrong_dlc``, ``remote_frames``, ``bus_off``) take effect here."""
        if self._faults is None:
            return False, 0.0
        silent, delay, dlc, remote, bus_off = False, 0.0, None, False, False
        for f in self._faults("can"):
            if f.kind in _SILENT:
                silent = True
                bus_off = bus_off or f.kind == "bus_off"
            elif f.kind == "frames_delay":
                delay = max(delay, float(f.params["delay"]))
            elif f.kind == "wrong_dlc":
                dlc = int(f.params.get("dlc", 4))
            elif f.kind == "remote_frames":
                remote = True
        if bus_off != self._bus_off:
            self._bus_off = bus_off
            self._error_frame(CAN_ERR_BUSOFF if bus_off else CAN_ERR_RESTARTED)
        self.node.frame_hook = None if dlc is None else (lambda data, n=dlc: data[:n])
        if remote and not silent:
            self._remote_frames()
        return silent, delay

    def _send(self, msg: can.Message) -> bool:
        try:
            self.node.bus.send(msg, timeout=self.node.send_timeout)  # type: ignore[union-attr]
        except (can.CanError, OSError) as exc:
            log.warning("sim-plant CAN: cannot send a fault frame: %s", exc)
            return False
        return True

    def _error_frame(self, bits: int) -> None:
        if self._send(can.Message(arbitration_id=bits, is_error_frame=True, dlc=8,
                                  is_extended_id=False)):
            self.error_frames += 1

    def _remote_frames(self) -> None:
        for (arbitration_id, extended), length in self.node.sent_frames.items():
            if self._send(can.Message(arbitration_id=arbitration_id, is_extended_id=extended,
                                      is_remote_frame=True, dlc=min(length, 8))):
                self.remote_frames += 1

    def _sensor_values(self) -> dict[str, float]:
        raw = (self.plant.sensors_now() if self.plant is not None
               else dict(self.device.read(self.sensors)))
        values: dict[str, float] = {}
        for name in self.sensors:
            v = raw.get(name)
            if isinstance(v, tuple):
                v = v[0]
            if v is not None:
                values[name] = float(v)
        return values

    def _publish(self) -> None:
        """The sensor frames of the current state (as the transport faults allow), then, in
        lockstep, the ack of the current state (embedded or as a frame of its own)."""
        values = self._sensor_values()
        silent, delay = self._active_faults()
        self.publishes += 1
        if self.plant is None:  # real time: frames leave in order, each at its due time
            late = self._late
            late.append((time.monotonic() + delay, values))
            now = time.monotonic()
            while late and late[0][0] <= now:
                _, due = late.popleft()
                if silent:
                    self.suppressed += 1
                else:
                    self.delayed += delay > 0
                    self.node.write_outputs(due)
            return
        ls = self.lockstep
        assert ls is not None
        lag = math.ceil(delay / ls.period - 1e-9) if delay > 0 else 0
        history = self._history
        if lag != self._lag:  # a delay starts (frames sent from now on are late) or ends
            history.clear()   # (frames still in flight are overtaken by the fresh ones: dropped)
            self._lag = lag
        history.append(values)
        while len(history) > lag + 1:
            history.popleft()
        node = self.node
        # a frame fault cuts the sensor frames: the ack then goes in a frame of its own
        self._ack_out = self.plant.state if ls.embed and node.frame_hook is None else None
        sent = False
        if silent:
            self.suppressed += 1
        elif len(history) == lag + 1:  # state n - lag exists: its frames arrive now
            self.delayed += lag > 0
            self._send_sensors(history[0])
            sent = node.last_frame_hooked
        self._ack_out = None
        if not sent and node.send_frame(ls.ack_id, ls.extended, encode_ack(self.plant.state), what="ack"):
            self.ack_frames += 1

    def _ack_trailer(self, data: bytes) -> tuple[bytes, bool] | None:
        """The node's ``last_frame_hook`` (version 2): the ack of the publish as the trailer of
        its last sensor frame."""
        n = self._ack_out
        if n is None:
            return None
        pack, is_fd = self._packers[len(data)]
        return pack(data, n, KIND_ACK), is_fd

    def _send_sensors(self, values: Mapping[str, float]) -> None:
        """Send the sensor frames for ``values`` (raw, float): finite floats of ``IDENTITY``
        points (the mirrored layout of unbounded signals) go straight to
        :meth:`CanDriver.write_frames`, which is where :meth:`CanDriver.write_outputs` would
        pass them; anything else (a bounded signal to clamp, NaN, an unknown name) through
        :meth:`CanDriver.write_outputs`."""
        node = self.node
        outputs = node.outputs
        for name, v in values.items():
            p = outputs.get(name)
            if p is None or p.scaling is not IDENTITY or type(v) is not float or v - v != 0.0:
                node.write_outputs(values)
                return
        try:
            node.write_frames(values)
        except Exception as exc:  # as write_outputs: counted, never raised
            node.stats.record_error(Reason.DRIVER_ERROR, f"{node.name}: {type(exc).__name__}: {exc}")

    def _on_tick(self, m: int, kind: int) -> None:
        """``tick m`` (or a sync request) received, on the receive thread."""
        assert self.plant is not None
        with self._lock:
            if kind == TICK_ADVANCE:
                self.plant.tick(m, self._actuators())
            self._publish()  # the new state, or the current one again (duplicate, sync request)

    def _receive(self) -> None:
        """Lockstep: receive the frames until :meth:`stop`; the node driver decodes the
        actuators (:meth:`CanDriver.accept`), then the tick they carry (version 2) or a tick
        frame (version 1, and every sync request) is handled."""
        ls = self.lockstep
        assert ls is not None
        node, tick_key, lengths, stop = self.node, (ls.tick_id, ls.extended), self._rx_lengths, self._stop
        while not stop.is_set():
            msg = node.recv(0.1)  # a failing interface: counted by the driver, and no spin
            if msg is None:
                continue
            key = (msg.arbitration_id, msg.is_extended_id)
            if key == tick_key and not msg.is_error_frame:
                decoded = decode_tick(bytes(msg.data))
                if decoded is None:
                    self.bad_ticks += 1
                else:
                    self._handle_tick(*decoded)
                continue
            length = lengths.get(key)
            if length is None or msg.is_error_frame:
                node.accept(msg, msg.data)
                continue
            data, trailer = split_trailer(msg.data, length)
            node.accept(msg, data)
            if trailer is None:
                continue
            if trailer[1] == KIND_ACK:  # another simulator on the bus? not ours to take
                node.stats.count("lockstep_foreign_ack")
            else:
                self._handle_tick(*trailer)

    def _handle_tick(self, n: int, kind: int) -> None:
        try:
            self._on_tick(n, kind)
        except Exception:  # the receive thread must survive a failing device
            log.exception("sim-plant CAN: tick handling failed")

    def _realtime(self) -> None:
        step = self.realtime_step
        t0 = time.monotonic()
        k = 0
        while not self._stop.wait(max(0.0, t0 + k * step - time.monotonic())):
            k += 1
            acts = self._actuators()
            if acts:
                self.device.write(acts)
            self.device.advance_to(time.monotonic() - t0)
            self._publish()
