"""What a rig device and its host exchange, without ROS: the set-up it runs
(:class:`Setup`), the commands and queries it answers (:class:`DeviceLike`) and where it
sends what it produces (:class:`Outputs`).

Two devices implement :class:`DeviceLike`: :class:`hill_rig_ros.device.Device` in a
thread of the host's process and :class:`hill_rig_ros.device_process.DeviceProcess` in
a process of its own; the rig node drives either through this interface and is their
:class:`Outputs`.
"""
from __future__ import annotations

import array
import dataclasses
from typing import Callable, Protocol

from .model import Extensions, Mode, Rig, TrialPlan

__all__ = ["Setup", "DeviceLike", "Outputs"]


@dataclasses.dataclass(frozen=True)
class Setup:
    """The model set-up a device runs (typed snapshot of the node's model parameters)."""
    mode: str
    load_kg: float
    length_m: float
    variant: str
    coulomb_friction_N: float
    series_compliance_m_per_N: float
    activation: str
    activation_length_exponent: float = 0.0  # 1; Eq. 1 unless set

    def build(self, config) -> Rig:
        """The core Rig for this set-up (the core validates: ValueError otherwise)."""
        ext = Extensions(coulomb_friction_N=self.coulomb_friction_N,
                         series_compliance_m_per_N=self.series_compliance_m_per_N,
                         activation=self.activation,
                         activation_length_exponent=self.activation_length_exponent)
        return Rig(config, self.mode,
                   load_kg=None if self.mode == Mode.ISOMETRIC.value else self.load_kg,
                   length_m=None if self.length_m == 0.0 else self.length_m,
                   variant=self.variant, extensions=ext)


#: the node parameters a Setup is made of: its fields, in order
Setup.KEYS = tuple(f.name for f in dataclasses.fields(Setup))


class Outputs(Protocol):
    """Where a device sends what it produces (the rig node publishes it). Every method is
    called from the device thread with the device lock held, except ``on_log``."""

    def on_tick(self, k_device: int, reading, stim: float) -> None:
        """The live readings of tick ``k_device`` (instrument reading, STIM applied)."""

    def on_batch(self, rows: array.array, n_rows: int) -> None:
        """``n_rows`` rows of the lossless sample record (row-major, columns as the
        device's ``columns``); the device does not touch ``rows`` afterwards."""

    def on_state(self, state: dict) -> None:
        """The state JSON object changed (or its heartbeat is due)."""

    def on_trial_end(self) -> None:
        """A trial ended (done or aborted), after its last batch and state."""

    def on_log(self, level: str, text: str) -> None:
        """A message for the log (level: info, warning, error)."""


class DeviceLike(Protocol):
    """The commands and queries of a rig device. Commands are thread-safe and act at the
    next tick; those that can be refused answer (success, message) or the reason."""

    seed: int
    """Noise seed of the run (msg_defs: rig parameter ``seed``); read at each trial start."""

    @property
    def epoch_ns(self) -> int:
        """Device clock epoch: tick k_device is stamped epoch_ns + k_device * 1 ms."""

    @property
    def busy(self) -> int | None:
        """The trial number that runs or is about to start, else None."""

    def start(self) -> None:
        """Start the device loop."""

    def stop(self) -> None:
        """Stop the device loop (a running trial stays as it is)."""

    def count(self, key: str) -> None:
        """Count one event of ``key`` (e.g. params_rejected) in the diagnostics."""

    def set_stim(self, v: float, clamp: bool) -> str | None:
        """Live STIM from the next tick; the reason text when rejected or clamped."""

    def trigger(self, hold: bool) -> tuple[bool, str]:
        """Hold (electromagnet on) or release the load."""

    def reset(self) -> str:
        """Back to the start state; aborts a running trial."""

    def start_trial(self, plan: TrialPlan, protocol_trial: int | None = None
                    ) -> tuple[bool, str]:
        """Run ``plan`` (on the 1 ms tick grid) from the next tick; ``protocol_trial``
        (1, 2, ...) is the trial's index in its protocol and chooses its noise stream
        (None: the device's own trial id does, and the device logs that)."""

    def replace_rig(self, setup: Setup, rig: Rig | None = None) -> None:
        """Run ``setup`` from the next tick (a running trial ends as idle)."""

    def publish_state(self) -> None:
        """Send the state JSON to the outputs now."""

    def state(self) -> dict:
        """The state JSON object (format hill-rig-state/1)."""

    def diagnostics(self, window: bool = False, extra: Callable[[], dict] | None = None
                    ) -> dict:
        """Loop statistics (the values of the /diagnostics status)."""
