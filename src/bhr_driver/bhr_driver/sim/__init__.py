"""Simulated AX-12A chain: the device side of Dynamixel Protocol 1.0, for running the driver without hardware.

Written from the AX-12A e-Manual and independent of the driver's codec, so each checks the other.
Importing this package registers the ``bhrsim://NAME`` pyserial URL handler (see
:mod:`bhr_driver.sim.protocol_bhrsim`).
"""

import serial

from bhr_driver.sim.chain import (
    ChainStats,
    FaultConfig,
    ManualClock,
    Reply,
    ServoSpec,
    SimChain,
    SimClock,
    SimConfig,
    SimConfigError,
    default_config_dir,
    load_sim_config,
    sim_config_from_dict,
)
from bhr_driver.sim.ports import PtyServer, TcpServer
from bhr_driver.sim.protocol_bhrsim import register_chain, registered_chains, unregister_chain
from bhr_driver.sim.servo import SimServo

if "bhr_driver.sim" not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append("bhr_driver.sim")

__all__ = [
    "ChainStats",
    "FaultConfig",
    "ManualClock",
    "PtyServer",
    "Reply",
    "ServoSpec",
    "SimChain",
    "SimClock",
    "SimConfig",
    "SimConfigError",
    "SimServo",
    "TcpServer",
    "default_config_dir",
    "load_sim_config",
    "register_chain",
    "registered_chains",
    "sim_config_from_dict",
    "unregister_chain",
]
