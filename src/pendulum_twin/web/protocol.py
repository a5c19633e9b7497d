"""The remote lab's messages: the JSON-LD context, the state message, the commands, the rate bound.

Pure functions on dicts and text (no web framework): the server (:mod:`.app`) and the
stations (:mod:`.station`) build and check every message here, the tests read the same.

**State** (server -> page, one per sample of the rig, as JSON-LD): a
``sosa:Observation`` of the rig (``rig``: ``sosa:hasFeatureOfInterest``; ``sensor``:
``sosa:madeBySensor``, the board's encoder and accelerometer) made at ``board_time``
[s, the board's own clock: ``micros`` / 1e6 for the letters firmware] and received by
the gateway at ``gateway_time`` [s since the Unix epoch] (``result_time``, the same as
``xsd:dateTime``: ``sosa:resultTime``), with the state in SI units at the top level:
``x`` [m], ``x_dot`` [m/s], ``theta`` [rad, 0 hanging, pi upright], ``theta_dot``
[rad/s], ``energy`` [J] and ``command`` [ms, signed; the pulse in force or in flight, 0:
the bridge brakes].  Each of these terms is a property of the project's vocabulary
(:data:`VOCAB`, served at ``/vocab.jsonld``): a ``rdfs:subPropertyOf
sosa:hasSimpleResult`` with its QUDT unit (``qudt:hasUnit``, e.g. ``unit:M``) and
quantity kind.  ``@context`` is the URL of :data:`CONTEXT` (served at
``/context.jsonld``), so a message is about 400 bytes, not 2 kB.

**Commands** (page -> server, JSON objects of one member): ``{"key": "a"}`` (one of the
rig's keys), ``{"action": 3}`` (a Lab action 0-8), ``{"control": "on"|"off"|"toggle"}``
(the play window's ``g``: the pulse swing-up and balance drives, and back), ``{"record":
"start"|"stop"}``, ``{"drive": true|false}`` (take or give back the rig), ``{"rearm":
true}`` (a new closed loop after the watchdog stopped one), ``{"ping": N}`` (answered by
``{"msg": "pong", "ping": N, ...}``).  Anything else is answered by ONE error message
(:func:`error_message`) and nothing happens.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import time

from ..device.commands import ACTION_PULSES, KEY_PULSES
from ..errors import WebError
from ..physics.layout import S_TH, S_THD, S_X, S_XD

#: The vocabulary's namespace: the project's own terms (defined in :data:`VOCAB`).
PT = "urn:pendulum-twin:vocab#"
SOSA = "http://www.w3.org/ns/sosa/"
QUDT = "http://qudt.org/schema/qudt/"
UNIT = "http://qudt.org/vocab/unit/"
QK = "http://qudt.org/vocab/quantitykind/"
XSD = "http://www.w3.org/2001/XMLSchema#"
RDFS = "http://www.w3.org/2000/01/rdf-schema#"
RDF = "http://www.w3.org/1999/02/22-rdf-syntax-ns#"

#: Longest text message a client may send [characters]; the websocket's own frame limit
#: (uvicorn's ``ws_max_size``) is :data:`MAX_FRAME` bytes.
MAX_MESSAGE = 256
MAX_FRAME = 4096

#: term -> (property in PT, QUDT unit, QUDT quantity kind, label): the state's quantities
QUANTITIES: dict[str, tuple[str, str, str, str]] = {
    "x": ("cartPosition", "M", "Length", "cart position along the track, +x to the right"),
    "x_dot": ("cartVelocity", "M-PER-SEC", "LinearVelocity", "cart velocity"),
    "theta": ("rodAngle", "RAD", "PlaneAngle", "rod angle, 0 hanging, pi upright, counter-clockwise"),
    "theta_dot": ("rodAngularVelocity", "RAD-PER-SEC", "AngularVelocity", "rod angular velocity"),
    "energy": ("energy", "J", "Energy", "the cart-pendulum's mechanical energy (MODEL.md)"),
    "command": ("commandInForce", "MilliSEC", "Time",
                "the signed length of the pulse in force or in flight (negative: towards -x; 0: braked)"),
    "board_time": ("boardTime", "SEC", "Time", "the sample's time on the board's clock"),
    "gateway_time": ("gatewayTime", "SEC", "Time", "when the gateway received the sample, since the Unix epoch"),
}

#: The JSON-LD context of every state message (served at ``/context.jsonld``).
CONTEXT: dict = {
    "@context": {
        "@version": 1.1,
        "sosa": SOSA, "qudt": QUDT, "unit": UNIT, "xsd": XSD, "pt": PT,
        "rig": {"@id": "sosa:hasFeatureOfInterest", "@type": "@id"},
        "sensor": {"@id": "sosa:madeBySensor", "@type": "@id"},
        "result_time": {"@id": "sosa:resultTime", "@type": "xsd:dateTime"},
        "msg": {"@id": "pt:messageKind"},
        "seq": {"@id": "pt:sequence", "@type": "xsd:integer"},
        "encoder": {"@id": "pt:encoderCounts", "@type": "xsd:integer"},
        "accel": {"@id": "pt:accelerometerCounts", "@container": "@list"},
        "drive": {"@id": "pt:driver"},
        "twin": {"@id": "pt:shadowTwin"},
        "estimate": {"@id": "pt:estimate"},
        "controller": {"@id": "pt:controller"},
        **{term: {"@id": f"pt:{prop}", "@type": "xsd:double"} for term, (prop, *_rest) in QUANTITIES.items()},
    }
}

#: The vocabulary (served at ``/vocab.jsonld``): each quantity's unit and kind in QUDT.
VOCAB: dict = {
    "@context": {"sosa": SOSA, "qudt": QUDT, "unit": UNIT, "quantitykind": QK, "rdfs": RDFS, "rdf": RDF, "pt": PT,
                 "qudt:hasUnit": {"@type": "@id"}, "qudt:hasQuantityKind": {"@type": "@id"},
                 "rdfs:subPropertyOf": {"@type": "@id"}},
    "@graph": [{"@id": f"pt:{prop}", "@type": "rdf:Property",
                "rdfs:label": label, "rdfs:subPropertyOf": "sosa:hasSimpleResult",
                "qudt:hasUnit": f"unit:{unit}", "qudt:hasQuantityKind": f"quantitykind:{kind}"}
               for prop, unit, kind, label in QUANTITIES.values()],
}


def rig_iri(rig_id: str) -> str:
    """The rig's identity as an IRI (``sosa:hasFeatureOfInterest``)."""
    return f"urn:pendulum-twin:rig:{rig_id}"


def iso_time(epoch: float) -> str:
    """Seconds since the Unix epoch as ``xsd:dateTime`` in UTC, to the microsecond."""
    return _dt.datetime.fromtimestamp(epoch, _dt.timezone.utc).isoformat(timespec="microseconds")


def _num(v: float, digits: int = 6) -> float | None:
    v = float(v)
    return round(v, digits) if math.isfinite(v) else None


def state_message(context_url: str, rig_id: str, seq: int, board_time: float, gateway_time: float,
                  state, command: int, energy: float, *, encoder: int | None = None,
                  accel: tuple | None = None, drive: str = "brake", controller: str = "keys",
                  twin: tuple[float, float] | None = None, estimate: tuple[float, float] | None = None) -> dict:
    """One state message (a dict; ``json.dumps`` it once for every viewer).

    ``state``: a model state (N_STATE,) (physics.layout's order); ``command``:
    the signed pulse [ms] in force or in flight (0: braked); ``twin``, ``estimate``:
    (x, theta) of the shadow twin and of the tracker's estimate, drawn beside the rig.
    """
    msg = {"@context": context_url, "@id": f"{rig_iri(rig_id)}/sample/{seq}", "@type": "sosa:Observation",
           "msg": "state", "rig": rig_iri(rig_id), "sensor": f"{rig_iri(rig_id)}/board", "seq": int(seq),
           "board_time": _num(board_time), "gateway_time": round(float(gateway_time), 6),
           "result_time": iso_time(gateway_time),
           "x": _num(state[S_X]), "x_dot": _num(state[S_XD]), "theta": _num(state[S_TH]),
           "theta_dot": _num(state[S_THD]),
           "energy": _num(energy), "command": int(command), "drive": drive, "controller": controller}
    if encoder is not None:
        msg["encoder"] = int(encoder)
    if accel is not None:
        msg["accel"] = [None if a is None or not math.isfinite(float(a)) else int(a) for a in accel]
    if twin is not None:
        msg["twin"] = {"x": _num(twin[0]), "theta": _num(twin[1])}
    if estimate is not None:
        msg["estimate"] = {"x": _num(estimate[0]), "theta": _num(estimate[1])}
    return msg


def error_message(text: str) -> str:
    """The one reply to a bad message: ``{"msg": "error", "error": text}`` as JSON text."""
    return json.dumps({"msg": "error", "error": text})


#: The commands a client may send: name -> what its value must be (for the error message)
COMMANDS = {"key": f"one of the rig's keys {' '.join(KEY_PULSES)}", "action": "a Lab action index 0-8",
            "control": '"on", "off" or "toggle"', "record": '"start" or "stop"', "drive": "true or false",
            "rearm": "true", "ping": "a number"}


def parse_command(text) -> tuple[str, object]:
    """A client's message -> (command, value); :class:`~pendulum_twin.errors.WebError`
    naming what is wrong otherwise.  ``key`` and ``action`` come back as the pulse's
    signed length [ms] under the name ``pulse`` (an action 0 is a pulse of 0: nothing)."""
    if not isinstance(text, str):
        raise WebError("message: expected JSON text, got binary data")
    if len(text) > MAX_MESSAGE:
        raise WebError(f"message: {len(text)} characters; expected at most {MAX_MESSAGE}")
    try:
        obj = json.loads(text)
    except (ValueError, RecursionError):
        raise WebError(f"message {text[:40]!r}: not JSON; expected an object such as {{\"key\": \"a\"}}") from None
    if not isinstance(obj, dict) or len(obj) != 1:
        raise WebError(f"message {text[:40]!r}: expected an object of one member, one of {', '.join(COMMANDS)}")
    (name, value), = obj.items()
    if name not in COMMANDS:
        raise WebError(f"message: unknown command {name[:20]!r}; expected one of {', '.join(COMMANDS)}")
    bad = WebError(f"{name}: {json.dumps(value)[:30]}; expected {COMMANDS[name]}")
    if name == "key":
        if not isinstance(value, str) or value not in KEY_PULSES:
            raise bad
        return "pulse", KEY_PULSES[value]
    if name == "action":
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < len(ACTION_PULSES):
            raise bad
        return "pulse", ACTION_PULSES[value]
    if name == "control" and value not in ("on", "off", "toggle"):
        raise bad
    if name == "record" and value not in ("start", "stop"):
        raise bad
    if name == "drive" and not isinstance(value, bool):
        raise bad
    if name == "rearm" and value is not True:
        raise bad
    if name == "ping" and (isinstance(value, bool) or not isinstance(value, (int, float))
                           or not math.isfinite(value)):
        raise bad
    return name, value


class RateLimit:
    """A token bucket: ``rate`` messages per second on average, ``burst`` at once.

    :meth:`allow` is True for a message within the bound; False drops it (the caller
    answers with one error, at most once a second: :meth:`should_warn`)."""

    def __init__(self, rate: float = 20.0, burst: float = 10.0, clock=time.monotonic):
        self.rate, self.burst, self.clock = float(rate), float(burst), clock
        self.tokens = self.burst
        self._t = clock()
        self._warned = -math.inf
        self.dropped = 0

    def allow(self) -> bool:
        now = self.clock()
        self.tokens = min(self.burst, self.tokens + (now - self._t) * self.rate)
        self._t = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        self.dropped += 1
        return False

    def should_warn(self) -> bool:
        now = self.clock()
        if now - self._warned >= 1.0:
            self._warned = now
            return True
        return False
