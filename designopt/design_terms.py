"""The design terms: one record per objective term, the only place a term is defined.

A term is what a design objective weights (``design.weights``) or a Pareto study trades
(``pareto.objectives``). Its record says what it measures and how every part of designopt finds
it: the signals it reads in the design model, its key in the design summary, the `simulate`
metric that measures it independently, its unit. The config schema, the design model (which
extremes and quadratures it tracks), the shooting and collocation NLPs, robust design, Pareto
studies, sensitivity and the round-trip check all read these records; a new term is one record
here (and its test).

Kinds, each with its own NLP form (designopt.problems.optimize, problems.collocation):

* ``peak``: the largest |signal - rest| over the run and over ``signals``, an epigraph variable
  over every signal's located maximum above and minimum below rest (or the peak grid);
* ``rms``: the RMS deviation from rest of one coordinate over the run (a quadrature state);
* ``muzzle``: the largest angular pointing error at a projectile's exit (an epigraph over rounds);
* ``spread``: the burst's extreme spread on the target (an epigraph over the pairs of rounds);
* ``mean_radius``: the burst's mean radius on the target (a smooth function of the impacts).
"""
from __future__ import annotations

from dataclasses import dataclass

from designopt.model.robot_params import UNITS

#: the suspension units' compressions, the signals of suspension travel
COMPRESSIONS = tuple(f"{u}_compression" for u in UNITS)


@dataclass(frozen=True)
class Term:
    name: str
    kind: str                 # peak | rms | muzzle | spread | mean_radius (module docstring)
    unit: str                 # of its value in the design summary and of its normalization
    summary_key: str          # its key in the design summary (designopt.problems.terms.summarize)
    simulated: str            # the `designopt simulate` metric that measures it (a list: its largest entry)
    doc: str                  # what it is, for the config reference
    signals: tuple = ()       # peak, rms: the coordinates or signals whose deviation from rest it measures

    @property
    def epigraph(self) -> bool:
        """A non-smooth maximum, taken as an epigraph variable in the NLP."""
        return self.kind in ("peak", "muzzle", "spread")


TERMS: dict[str, Term] = {t.name: t for t in (
    Term("pitch", "peak", "rad", "pitch_peak", "pitch_max_rad", "peak |pitch| from rest over the run",
         ("pitch",)),
    Term("x", "peak", "m", "x_peak", "x_max_m", "peak |x| from rest over the run", ("x",)),
    Term("z", "peak", "m", "z_peak", "z_max_m", "peak |z| from rest over the run: the platform's bounce", ("z",)),
    Term("pitch_rms", "rms", "rad", "pitch_rms", "pitch_rms_rad", "RMS deviation of pitch from rest over the run",
         ("pitch",)),
    Term("x_rms", "rms", "m", "x_rms", "x_rms_m", "RMS deviation of x from rest over the run", ("x",)),
    Term("muzzle", "muzzle", "rad", "muzzle_peak", "muzzle_error_rad",
         "largest angular pointing error at a projectile's exit"),
    Term("recoil_travel", "peak", "m", "recoil_travel_m", "recoil_max_m",
         "largest recoil on an elastic mount from rest", ("recoil",)),
    Term("suspension_travel", "peak", "m", "suspension_travel_m", "suspension_travel_max_m",
         "largest travel of any suspension unit from rest", COMPRESSIONS),
    Term("dispersion_spread", "spread", "mm", "dispersion_extreme_spread_mm", "dispersion_extreme_spread_mm",
         "the burst's extreme spread on the target, mm; 2 rounds or more"),
    Term("dispersion_mean_radius", "mean_radius", "mm", "dispersion_mean_radius_mm", "dispersion_mean_radius_mm",
         "the burst's mean radius on the target, mm; 2 rounds or more"),
)}

#: every term's name, in the records' order
OBJECTIVE_TERMS = tuple(TERMS)
#: the terms on the target (designopt.model.dispersion): they need a burst
DISPERSION_TERMS = tuple(n for n, t in TERMS.items() if t.kind in ("spread", "mean_radius"))


def terms_doc() -> str:
    """The terms for the config reference: ``name (what it is)``, comma-separated."""
    return ", ".join(f"{t.name} ({t.doc})" for t in TERMS.values())
