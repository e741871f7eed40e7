"""The only place conversion factors live. Inside aptlab everything is SI.

Multiply a value in the named unit by the factor to get SI; divide to go back.
"""

import math

G_MPS2 = 9.80665
"""Standard gravity [m/s^2] (ISO 80000-3)."""

DEG = math.pi / 180.0
"""One degree in radians."""

KMH = 1.0 / 3.6
"""One km/h in m/s."""

KW = 1e3
"""One kW in W."""

KN = 1e3
"""One kN in N."""

LBF = 4.4482216152605
"""One pound-force in N (exact, NIST SP 811)."""

KIP = 1e3 * LBF
"""One kip (1000 lbf) in N."""

INCH = 0.0254
"""One inch in m (exact)."""

NS_PER_S = 1_000_000_000
"""Nanoseconds per second: timestamps are int64 nanoseconds."""


SUFFIX_UNITS = {"N": "newton", "Nm": "newton * meter", "rad": "radian", "radps": "radian / second",
                "m": "meter", "mps": "meter / second", "mps2": "meter / second ** 2", "s": "second"}
"""The SI unit that each unit suffix of aptlab's field names stands for (``fz_N``,
``speed_radps``), as the units library spells it."""


def si_unit_of(name: str) -> str | None:
    """The SI unit of the field ``name`` by its suffix (``fz_N`` -> newton), None without one."""
    return SUFFIX_UNITS.get(name.rsplit("_", 1)[-1]) if "_" in name else None


def factor_to(unit: str, target: str) -> float:
    """Multiply a value in ``unit`` (any the pint library reads: kN, lbf, deg, rpm, mm,
    us ...) by this to get it in ``target``. ValueError naming the unit when pint does
    not know it, when it is not of ``target``'s dimension, or when it is not a plain
    scale (a temperature in degC has an offset)."""
    ureg = _registry()
    import pint

    try:
        src, dst = ureg.Quantity(1.0, unit), ureg.Quantity(1.0, target)
        if src.dimensionality != dst.dimensionality:
            raise ValueError(f"{unit!r} is {src.dimensionality}, expected a unit of {dst.units} ({dst.dimensionality})")
        if ureg.Quantity(0.0, unit).to(target).magnitude != 0.0:
            raise ValueError(f"{unit!r} has an offset; expected a unit that is a plain scale of {dst.units}")
        factor = float(src.to(target).magnitude)
    except (pint.errors.UndefinedUnitError, pint.errors.DefinitionSyntaxError, AttributeError, TypeError) as exc:
        raise ValueError(f"{unit!r} is not a unit the pint library knows ({exc})") from None
    # pint's chain of scale factors leaves us -> ns at 999.9999999999999: a factor within a
    # few ulps of a 12-digit number is that number
    short = float(f"{factor:.12g}")
    return short if abs(short - factor) <= 4.0 * math.ulp(factor) else factor


_REGISTRY: list = []


def _registry():
    """The one pint registry (built on first use: importing pint takes ~0.7 s)."""
    if not _REGISTRY:
        import pint

        _REGISTRY.append(pint.UnitRegistry())
    return _REGISTRY[0]
