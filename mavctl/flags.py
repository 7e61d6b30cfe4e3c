"""The command-line flags for link faults and signing, shared by ``mavctl`` and ``sitl-plant``.

Both programs take the same flags, so ``mavctl sitl`` hands its own to the plant it
starts (``forward_fault_arguments``): the plant then injects the faults of the telemetry
direction and signs with the same key, the bridge the command direction. The fault model
and the signing they configure are the wire's (``mavctl.link.faults``,
``mavctl.link.signing``); this module is the argparse side of them, beside the two
command lines and below both.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import time
from dataclasses import dataclass
from pathlib import Path

from mavctl.link import codec
from mavctl.link.faults import LinkFaults, with_overrides
from mavctl.link.signing import KEY_LEN, SigningConfig, signing_config

# flag -> DirectionFaults field
FAULT_FLAGS: dict[str, str] = {
    "--loss": "loss",
    "--burst-enter": "burst_enter",
    "--burst-exit": "burst_exit",
    "--delay-ms": "delay_ms",
    "--jitter-ms": "jitter_ms",
    "--duplicate": "duplicate",
    "--reorder": "reorder",
    "--corrupt": "corrupt",
}


def add_link_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "link faults (both directions; a scenario's [link] table can set them per direction)"
    )
    helps = {
        "loss": "independent loss probability per datagram",
        "burst_enter": "burst loss (Gilbert–Elliott): P(good -> bad) per datagram",
        "burst_exit": "burst loss: P(bad -> good) per datagram (default 0.25)",
        "delay_ms": "fixed one-way delay, ms",
        "jitter_ms": "extra delay uniform in [0, J] ms (reorders when J > the period)",
        "duplicate": "probability a datagram arrives twice",
        "reorder": "probability a datagram is held back 3 ms",
        "corrupt": "probability 1-3 bytes of a datagram are replaced",
    }
    for flag, name in FAULT_FLAGS.items():
        g.add_argument(flag, type=float, default=None, dest=f"link_{name}", help=helps[name])
    g.add_argument(
        "--outage",
        action="append",
        default=[],
        metavar="START:END",
        help="no datagram at all between these link times, s (repeatable)",
    )
    g.add_argument("--link-seed", type=int, default=None, help="seed of the fault draws")
    s = p.add_argument_group("MAVLink 2 signing")
    s.add_argument(
        "--signing-key",
        type=Path,
        default=None,
        metavar="FILE",
        help="32-byte key (raw, or 64 hex digits): sign and require signatures",
    )
    s.add_argument(
        "--signing-passphrase",
        default=None,
        metavar="TEXT",
        help="key = SHA-256 of this passphrase (instead of --signing-key)",
    )
    s.add_argument("--link-id", type=int, default=0, help="signing link id (default 0)")
    s.add_argument(
        "--signing-state",
        type=Path,
        default=None,
        metavar="FILE",
        help="where the last signing timestamp is kept (default: next to the key "
        "file, or none with a passphrase: then the wall clock alone)",
    )
    s.add_argument(
        "--allow-unsigned-heartbeat",
        action="store_true",
        help="accept HEARTBEAT and RADIO_STATUS unsigned (nothing else)",
    )


def _outage(text: str) -> tuple[float, float]:
    start, sep, end = text.partition(":")
    try:
        if not sep:
            raise ValueError
        return (float(start), float(end))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START:END seconds, got {text!r}") from None


def link_faults(args: argparse.Namespace, base: LinkFaults) -> LinkFaults:
    """``base`` (the scenario's [link]) with the command-line flags applied to both ways."""
    overrides: dict[str, object] = {}
    for name in FAULT_FLAGS.values():
        value = getattr(args, f"link_{name}", None)
        if value is not None:
            overrides[name] = value
    if args.outage:
        overrides["outage"] = [list(_outage(w)) for w in args.outage]
    return with_overrides(base, overrides, args.link_seed)


def signing(args: argparse.Namespace, who: str) -> SigningConfig | None:
    state = args.signing_state
    if state is None and args.signing_key is not None:
        state = args.signing_key.with_name(f"{args.signing_key.name}.{who}.timestamp")
    return signing_config(
        args.signing_key,
        args.signing_passphrase,
        link_id=args.link_id,
        state_file=state,
        allow_unsigned_heartbeat=args.allow_unsigned_heartbeat,
    )


def attach_signing(
    config: SigningConfig | None, encoder: codec.Encoder, decoder: codec.Decoder
) -> None:
    """Sign what ``encoder`` frames and verify what ``decoder`` reads (wall clock)."""
    if config is None:
        return
    encoder.signer = config.signer(time.time)
    decoder.verifier = config.verifier(time.time)


@dataclass(frozen=True, slots=True)
class SitlSigning:
    """The signing of a ``mavctl sitl`` run: the bridge's config, and what the plant child
    gets (the key goes through an inherited pipe, ``plant_args`` hold no secret)."""

    config: SigningConfig | None
    source: str  # "random per run", "key file", "passphrase" or "off"
    plant_args: tuple[str, ...] = ()

    def manifest(self) -> dict[str, object]:
        """What the run folder records: whether signing was on, never the key."""
        if self.config is None:
            return {"on": False}
        return {
            "on": True,
            "key": self.source,
            "key_fingerprint": key_fingerprint(self.config.key),
            "link_id": self.config.link_id,
        }


def key_fingerprint(key: bytes) -> str:
    """A short public name of a key (16 hex digits of a domain-separated SHA-256)."""
    return hashlib.sha256(b"mavctl signing key fingerprint\0" + key).hexdigest()[:16]


def sitl_signing(args: argparse.Namespace) -> SitlSigning:
    """``mavctl sitl`` signs by default with a fresh random key for the run (the key never
    leaves the two processes); ``--signing-key``/``--signing-passphrase`` choose the key,
    ``--no-signing`` turns it off."""
    if getattr(args, "no_signing", False):
        if args.signing_key is not None or args.signing_passphrase is not None:
            raise ValueError("--no-signing and a signing key contradict each other")
        return SitlSigning(None, "off")
    given = signing(args, "bridge")
    plant: list[str] = ["--link-id", str(args.link_id)]
    if args.allow_unsigned_heartbeat:
        plant.append("--allow-unsigned-heartbeat")
    if given is None:
        config = SigningConfig(os.urandom(KEY_LEN), args.link_id)
        return SitlSigning(config, "random per run", tuple(plant))
    if args.signing_key is not None:
        state = args.signing_key.with_name(f"{args.signing_key.name}.plant.timestamp")
        plant += ["--signing-state", str(state)]
        return SitlSigning(given, "key file", tuple(plant))
    return SitlSigning(given, "passphrase", tuple(plant))


SECRET_FLAGS = ("--signing-passphrase",)


def redact_argv(argv: list[str]) -> list[str]:
    """``argv`` with the value of every secret flag replaced (for manifests and logs)."""
    out: list[str] = []
    hide = False
    for a in argv:
        if hide:
            out.append("<redacted>")
            hide = False
            continue
        flag, eq, _ = a.partition("=")
        if flag in SECRET_FLAGS:
            if eq:
                out.append(f"{flag}=<redacted>")
            else:
                out.append(a)
                hide = True
            continue
        out.append(a)
    return out


def forward_fault_arguments(args: argparse.Namespace) -> list[str]:
    """The same link-fault flags, for the plant child process (signing goes separately:
    ``sitl_signing``)."""
    out: list[str] = []
    for flag, name in FAULT_FLAGS.items():
        value = getattr(args, f"link_{name}", None)
        if value is not None:
            out += [flag, repr(float(value))]
    for w in args.outage:
        out += ["--outage", w]
    if args.link_seed is not None:
        out += ["--link-seed", str(args.link_seed)]
    return out


def forward_arguments(args: argparse.Namespace) -> list[str]:
    """The same link and signing flags, for a plant started by hand (the key file path or
    the passphrase on its command line: ``mavctl sitl`` does not use this)."""
    out = forward_fault_arguments(args)
    if args.signing_key is not None:
        out += ["--signing-key", str(args.signing_key)]
    if args.signing_passphrase is not None:
        out += ["--signing-passphrase", args.signing_passphrase]
    out += ["--link-id", str(args.link_id)]
    if args.allow_unsigned_heartbeat:
        out.append("--allow-unsigned-heartbeat")
    return out
