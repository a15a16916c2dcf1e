"""cbc target serve, cbc target probe: real-time targets."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from .common import _fail, _load, app, clean_errors


# ----------------------------------------------------------------------------- target

target_app = typer.Typer(no_args_is_help=True, help="Real-time targets (helic-daq protocol v3): a software-in-the-loop target to rehearse on, and a probe of any target.")
app.add_typer(target_app, name="target")


@target_app.command("serve")
@clean_errors
def target_serve(
    config: Path = typer.Argument(..., help="YAML config whose system and rig (modes, sensors, noise, delay, amplifier, drift) the target simulates."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to bind (loopback unless told otherwise: the protocol has no authentication)."),
    port: int = typer.Option(2350, "--port", help="Control (TCP) port; the stream's (UDP) is port + 1. 0 takes a free pair."),
    pace: float = typer.Option(1.0, "--pace", help="Rig seconds per wall-clock second (1 = real time; 5 runs the structure five times faster than real)."),
    drop_packets: float = typer.Option(0.0, "--drop-packets", help="Fraction of stream datagrams to drop, for fault testing (0-1)."),
    max_gain: float = typer.Option(1e6, "--max-gain", help="Largest |ctrl_kp| [N/m] or |ctrl_kd| [N s/m] accepted; beyond it a write gets error 6."),
    no_lms: bool = typer.Option(False, "--no-lms", help="Serve a plain helic-daq device: no LMS on the target (no lms_mu, lms_reset parameters)."),
    watchdog: float = typer.Option(10.0, "--watchdog", help="Seconds without a request after which a client is taken for gone: the target disarms and drops it (the protocol's keep-alive gives up after 10 s)."),
    rest_reading: Optional[float] = typer.Option(None, "--rest-reading", help="helic-standard: the displacement sensor's reading at rest [its unit, e.g. mm]: the standoff (default: the channel's offset, 0 where it is auto)."),
    sample_rate: Optional[float] = typer.Option(None, "--sample-rate", help="The target's sample rate [Hz] (helic-daq's presets: 1000, 2000, 4000, 8000); default: the config's experiment.sample_rate."),
):
    """Serve the config's simulated rig as a protocol-v3 target with helic-daq's base registry
    (identity, timing diagnostics, the table player, arm/safety with a latched trip, mcu_reboot)
    and the discovery beacon on port + 2, free-running at --pace times real time, in the config's
    target.device dialect: cbc (PD toward target_coeffs plus forcing_coeffs in SI, an LMS while
    lms_mu > 0) or helic-standard (helic-daq's StandardProgram: sources in device units, its PID
    in volts, no LMS). Prints 'listening on HOST:PORT (helic-v3, RATE Hz, pace X)'; SIGINT or
    SIGTERM end it (exit 0); SIGHUP resets it (disarmed, parameters at their defaults, uptime from 0)."""
    import signal

    from ..rig.target import SoftwareTarget

    cfg = _load(config)
    if not pace > 0:
        _fail("--pace: must be positive (rig seconds per wall-clock second)")
    if not 0.0 <= drop_packets < 1.0:
        _fail("--drop-packets: a fraction in [0, 1)")
    if not 0 <= port <= 65533:
        _fail(f"--port: {port} is not a port (0-65533: the stream takes port + 1, the beacon port + 2)")
    if sample_rate is not None:
        if not sample_rate > 0:
            _fail("--sample-rate: must be positive [Hz]")
        cfg = cfg.with_sample_rate(sample_rate)
    if rest_reading is not None and (cfg.target is None or not cfg.target.standard):
        _fail("--rest-reading: only for a helic-standard target (target.device: helic-standard)")
    try:
        server = SoftwareTarget(cfg, host=host, port=port, pace=pace, drop_packets=drop_packets, max_gain=max_gain,
                                seed=cfg.experiment.seed, lms=not no_lms, watchdog=watchdog, rest_reading=rest_reading)
    except OSError as exc:
        _fail(f"{host}:{port}: cannot listen ({exc.strerror or exc})")
    sys.setswitchinterval(1e-4)   # the control thread answers within 0.1 ms of the loop's
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: server.stop())
    signal.signal(signal.SIGHUP, lambda *_: server.reset())   # a target reset, for fault rehearsal
    typer.echo(f"listening on {server.host}:{server.port} (helic-v3, {server.sample_rate:g} Hz, pace {pace:g})")
    sys.stdout.flush()
    server.serve_forever()


@target_app.command("probe")
@clean_errors
def target_probe(
    address: str = typer.Argument(..., help="HOST:PORT of the target."),
    json_out: bool = typer.Option(False, "--json", help="One JSON document on stdout instead of the tables."),
    timeout: float = typer.Option(2.0, "--timeout", help="Seconds to wait for each answer."),
):
    """Print what a protocol-v3 target offers: its status, parameters (with their values; one too
    large for a response, such as a 4096-value table, is listed with its size and not read) and
    sources with their units. Reads any helic-daq v3 device, its own simulator included."""
    import json

    from ..rig.client import probe

    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit():
        _fail(f"{address!r} is not HOST:PORT")
    info = probe(host, int(port), timeout)
    if json_out:
        typer.echo(json.dumps(info, indent=2))
        return
    st = info["status"]
    typer.echo(f"{address}: helic-v3 (version {st['version']}), {st['sample_rate']:g} Hz, up {st['uptime_ms'] / 1000:.1f} s, "
               f"{st['n_params']} parameters, {st['n_sources']} sources")
    for prm in info["parameters"]:
        value = prm["value"]
        if value is None:
            shown = f"[{prm['size']} bytes: too large for one response, not read]"
        elif isinstance(value, list):
            shown = f"[{len(value)} values, |max| {max(abs(v) for v in value):.4g}]"
        else:
            shown = repr(value)
        typer.echo(f"  {prm['index']:3d} {prm['name']:<22} {prm['type']}x{prm['count']:<3} "
                   f"{'rw' if prm['writable'] else 'ro'}  {shown}")
    typer.echo("sources: " + ", ".join(f"{s['name']} [{s['unit']}]" for s in info["sources"]))
