"""What the page asks for: one render's settings, checked, and the command lines that repeat it.

The page sends its controls as query parameters (strings); :meth:`Settings.parse` checks
every one and names the parameter and its allowed range on a mistake, before any work.
:meth:`Settings.passband` is the :class:`gpulf.design.Passband` they describe and
:meth:`Settings.commands` the ``gpulf render`` / ``gpulf filter`` lines that compute the same
image outside the page.
"""

from __future__ import annotations

import shlex
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from .. import _checks
from ..design import Passband, passband
from ..errors import ParameterError

__all__ = ["FAMILIES", "METHODS", "QUERY", "Settings", "query_number"]

#: Passband families the page offers (the first three focus on the slope range).
FAMILIES = ("hyperfan", "dualfan", "plane", "hypercone", "gaussian")
#: ``spatial``: sparse FIR taps on a kernel backend (:class:`gpulf.ops.Renderer`);
#: ``exact``: the passband applied by FFT (no taps dropped).
METHODS = ("spatial", "exact")
#: The query parameters :meth:`Settings.parse` reads.
QUERY = ("family", "slope1", "slope2", "bw", "hypercone_bw", "hypercone_method", "rolloff", "order", "keep",
         "method", "backend", "device", "t", "s")
#: Largest slope magnitude the page accepts, pixels per view step.
MAX_SLOPE = 100.0


def _num(x: float) -> str:
    """A number as the shortest text that reads back as the same float."""
    return repr(float(x))


_REQUIRED = object()


def query_number(q: Mapping[str, str], name: str, default: Any = _REQUIRED, *, integer: bool = False, **bounds):
    """The number ``q[name]``, range-checked by :func:`gpulf._checks.number` (``bounds``);
    ``default`` when absent or empty (without a default, a missing value is an error)."""
    text = q.get(name, "")
    if text == "":
        if default is _REQUIRED:
            raise ParameterError(f"{name} is missing")
        return default
    try:
        value = int(text) if integer else float(text)
    except ValueError:
        kind = "an integer" if integer else "a number"
        raise ParameterError(f"{name} must be {kind}, got {text!r}") from None
    return _checks.number(name, value, integer=integer, **bounds)


@dataclass(frozen=True)
class Settings:
    """One render request.

    Attributes
    ----------
    family : str
        A key of :data:`FAMILIES`.
    slope1, slope2 : float
        Slope range, pixels per view step, ascending (the plane focuses on their midpoint).
    bw : float
        Bandwidth (-3 dB distance), cycles/sample, in (0, 0.5].
    hypercone_bw : float or None
        Hyperfan only: the hypercone's bandwidth (None: ``bw``).
    hypercone_method : {"rotated", "direct"}
    rolloff : {"gaussian", "butter"}
    order : float
        Butterworth order.
    keep : float
        Spatial method: fraction of the taps kept, in (0, 1].
    method : {"spatial", "exact"}
    backend : str or None
        Spatial method: the kernel backend (None: gpulf's default).
    device : int or None
        Index of the device within the backend (None: the backend's preferred device).
    view : (int, int)
        The output view ``(t, s)``.
    """

    family: str = "hyperfan"
    slope1: float = 0.0
    slope2: float = 1.0
    bw: float = 0.035
    hypercone_bw: float | None = None
    hypercone_method: str = "rotated"
    rolloff: str = "gaussian"
    order: float = 3.0
    keep: float = 0.02
    method: str = "spatial"
    backend: str | None = None
    device: int | None = None
    view: tuple[int, int] = (0, 0)

    @classmethod
    def parse(cls, q: Mapping[str, str], views: tuple[int, int], also: tuple[str, ...] = ()) -> Settings:
        """Settings from query parameters (every value a string; absent ones take defaults).

        ``views`` is the camera grid ``(Nt, Ns)``: the default view is its centre. A name
        that is neither a setting nor in ``also`` is refused (a typo is never ignored).
        """
        _checks.no_unknown("render", q, (*QUERY, *also))
        family = _checks.choice("family", q.get("family", "hyperfan"), FAMILIES)
        s1 = query_number(q, "slope1", 0.0, lo=-MAX_SLOPE, hi=MAX_SLOPE)
        s2 = query_number(q, "slope2", 1.0, lo=-MAX_SLOPE, hi=MAX_SLOPE)
        default_bw = 0.1 if family == "gaussian" else 0.035
        bw = query_number(q, "bw", default_bw, lo=0, lo_open=True, hi=0.5)
        hbw = query_number(q, "hypercone_bw", None, lo=0, lo_open=True, hi=0.5)
        hmethod = _checks.choice("hypercone_method", q.get("hypercone_method", "rotated"), ("rotated", "direct"))
        rolloff = _checks.choice("rolloff", q.get("rolloff", "gaussian"), ("gaussian", "butter"))
        order = query_number(q, "order", 3.0, lo=0.5, hi=20)
        keep = query_number(q, "keep", 0.02, lo=0, lo_open=True, hi=1)
        method = _checks.choice("method", q.get("method", "spatial"), METHODS)
        backend = q.get("backend") or None
        if backend is not None:
            from ..backends import names

            backend = _checks.choice("backend", backend, names())
        device = query_number(q, "device", None, integer=True, lo=0, hi=1023)
        nt, ns = views
        t = query_number(q, "t", (nt - 1) // 2, integer=True, lo=0, hi=nt - 1)
        s = query_number(q, "s", (ns - 1) // 2, integer=True, lo=0, hi=ns - 1)
        return cls(family, min(s1, s2), max(s1, s2), bw, hbw if family == "hyperfan" else None, hmethod,
                   rolloff, order, keep, method, backend, device, (t, s))

    def passband(self) -> Passband:
        """The passband these settings describe."""
        opts = {"rolloff": self.rolloff, **({"order": self.order} if self.rolloff == "butter" else {})}
        f = self.family
        if f == "hyperfan":
            return passband(f, slope1=self.slope1, slope2=self.slope2, bw=self.bw, hypercone_bw=self.hypercone_bw,
                            hypercone_method=self.hypercone_method, **opts)
        if f == "dualfan":
            return passband(f, slope1=self.slope1, slope2=self.slope2, bw=self.bw, **opts)
        if f == "plane":
            return passband(f, slope=(self.slope1 + self.slope2) / 2, bw=self.bw, **opts)
        if f == "hypercone":
            return passband(f, bw=self.bw, method=self.hypercone_method, **opts)
        return passband(f, bw=self.bw, **opts)

    def _passband_args(self) -> list[str]:
        p = self.passband().params
        f = self.family
        if f in ("hyperfan", "dualfan"):
            args = [f"--{f}", _num(p["slope1"]), _num(p["slope2"])]
        elif f == "plane":
            args = ["--plane", _num(p["slope"])]
        else:
            args = [f"--{f}"]
        args += ["--bw", _num(self.bw)]
        if self.hypercone_bw is not None:
            args += ["--hypercone-bw", _num(self.hypercone_bw)]
        if f in ("hyperfan", "hypercone") and self.hypercone_method != "rotated":
            args += ["--hypercone-method", self.hypercone_method]
        if self.rolloff != "gaussian":
            args += ["--rolloff", self.rolloff, "--order", _num(self.order)]
        return args

    def commands(self, source: str, output: str = "view.png") -> dict[str, str]:
        """Shell command lines computing this view outside the page.

        Returns
        -------
        dict
            ``spatial``: ``gpulf render --method spatial`` with the kept taps and backend;
            ``exact``: ``gpulf render --method fft`` (the exact view by 2D FFTs, as the page's
            exact method computes it); ``filter``: ``gpulf filter --method frequency --boundary
            zero``, the whole light field filtered exactly, of which the view equals ``exact``
            to float32 round-off; ``current``: ``spatial`` or ``exact``, as the settings' method says.
        """
        view = ["--view", str(self.view[0]), str(self.view[1])]
        pb = self._passband_args()
        head = ["gpulf", "render", source, output, *pb, *view]
        spatial = [*head, "--method", "spatial", "--keep", _num(self.keep)]
        if self.backend is not None:
            spatial += ["--backend", self.backend]
            if self.device is not None:
                spatial += ["--device", str(self.device)]
        exact = [*head, "--method", "fft"]
        whole = ["gpulf", "filter", source, output, *pb, "--method", "frequency", "--boundary", "zero", *view]
        lines = {"spatial": shlex.join(spatial), "exact": shlex.join(exact), "filter": shlex.join(whole)}
        lines["current"] = lines[self.method]
        return lines
