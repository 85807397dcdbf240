"""Interior ballistics of the 5.56x45 mm round: classical lumped-parameter (thermodynamic) model.

The paper solves "the internal ballistics problem" by the system of its ref. [25] and gives no
inputs; the model here is the classical one of that school (Serebryakov), as summarised in
``shared/reference/ballistics.md`` A.3:

* geometric form function  psi(z) = kappa z (1 + lambda z + mu z^2)   (z <= 1),
  second phase for perforated grains psi = chi_s z (1 + lambda_s z) for 1 < z <= z_k;
* burning law              dz/dt = p^nu / I_e;
* Resal's energy equation with the Noble-Abel covolume,
      p (W_psi + S l) = f omega psi - (k - 1) phi q v^2 / 2,
      W_psi = W_0 - (omega/delta)(1 - psi) - b omega psi;
* projectile               phi q dv/dt = S p,  dl/dt = v,  phi = phi_1 + omega / (3 q);
* the projectile is held until the space-mean pressure reaches the shot-start pressure p_0.

``p`` is the space-mean pressure. The pressure on the breech face (the paper's eq. 24) and on the
projectile base follow from the Lagrange gradient (gas velocity linear in the travel, density
uniform); the Pidduck-Kent profile is not used because omega/q = 0.42 is far below where the two
differ by more than a few per cent.

Heat loss to the barrel is not modelled: phi_1 absorbs it in the classical way. All functions are
pure and return CasADi expressions (SX or MX) of their arguments; SI units throughout.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import casadi as ca

from designopt.schema import param


@dataclass(frozen=True, kw_only=True)
class InteriorBallistics:
    """Charge, projectile, barrel and propellant data (SI). Sources are in the shipped config."""

    projectile_mass_kg: float = param(unit="kg", doc="projectile mass q", ge=5e-4, le=1.0)
    charge_mass_kg: float = param(unit="kg", doc="propellant charge mass omega", ge=1e-4, le=1.0)
    bore_area_m2: float = param(unit="m^2", doc="bore cross-section S", ge=1e-6, le=0.01)
    chamber_volume_m3: float = param(unit="m^3", doc="chamber volume W_0 behind the seated projectile", ge=1e-8, le=0.01)
    travel_to_muzzle_m: float = param(unit="m", doc="projectile travel l_d from its seated base to the muzzle", ge=0.01, le=20)
    propellant_force_J_kg: float = param(unit="J/kg", doc="propellant force f = R T_1", gt=1e5, le=2e6)
    adiabatic_index: float = param(unit="-", doc="ratio of specific heats k of the powder gas", gt=1.0, le=1.7)
    covolume_m3_kg: float = param(unit="m^3/kg", doc="Noble-Abel covolume b", ge=0, le=3e-3)
    propellant_density_kg_m3: float = param(unit="kg/m^3", doc="propellant solid density delta", gt=500, le=3000)
    flame_temperature_K: float = param(unit="K", doc="adiabatic flame temperature T_1 (reported only)", gt=500, le=5000)
    burn_exponent: float = param(unit="-", doc="burning-law exponent nu in dz/dt = p^nu / I_e", gt=0, le=1.5)
    burn_coefficient: float = param(unit="Pa^nu s", doc="burning coefficient I_e (Pa s when nu = 1)", gt=0, le=1e12)
    form_kappa: float = param(unit="-", doc="form-function coefficient kappa", gt=0, le=5)
    form_lambda: float = param(unit="-", doc="form-function coefficient lambda", ge=-1, le=5)
    form_mu: float = param(unit="-", doc="form-function coefficient mu", default=0.0, ge=-1, le=5)
    second_phase_z_k: Optional[float] = param(
        unit="-", doc="z at which a perforated grain has burnt out (null: single-phase, psi(1) = 1)",
        default=None, gt=1, le=3)
    second_phase_chi: float = param(unit="-", doc="second-phase form coefficient chi_s", default=0.0, ge=0, le=10)
    second_phase_lambda: float = param(unit="-", doc="second-phase form coefficient lambda_s", default=0.0, ge=-5, le=5)
    secondary_work_phi1: float = param(unit="-", doc="secondary-work coefficient phi_1 (phi = phi_1 + omega/(3q))", ge=1.0, le=1.5)
    shot_start_pressure_Pa: float = param(unit="Pa", doc="shot-start (forcing) pressure p_0", gt=0, le=2e8)
    ignition_pressure_Pa: Optional[float] = param(
        unit="Pa", doc="igniter pressure of a constant-volume pre-start phase (null: classical start at p_0)",
        default=None, gt=0, le=5e7)

    def check(self) -> None:
        loading = self.charge_mass_kg / self.chamber_volume_m3
        if loading >= self.propellant_density_kg_m3:
            raise ValueError("charge_mass_kg", f"a charge that fits the chamber (loading density "
                             f"{loading:.0f} kg/m^3 exceeds the propellant density)")
        if abs(_psi_end_of_first_phase(self) - 1.0) > 1e-9 and self.second_phase_z_k is None:
            raise ValueError("form_lambda", "kappa (1 + lambda + mu) = 1 for a single-phase grain "
                             f"(psi(1) = {_psi_end_of_first_phase(self):.6g})")
        if self.ignition_pressure_Pa is not None and self.ignition_pressure_Pa >= self.shot_start_pressure_Pa:
            raise ValueError("ignition_pressure_Pa", "a pressure below shot_start_pressure_Pa")


def _psi_end_of_first_phase(ib: InteriorBallistics) -> float:
    return ib.form_kappa * (1 + ib.form_lambda + ib.form_mu)


def phi(ib: InteriorBallistics) -> float:
    """Fictitiousness (secondary-work) coefficient phi = phi_1 + omega / (3 q) (A.3)."""
    return ib.secondary_work_phi1 + ib.charge_mass_kg / (3 * ib.projectile_mass_kg)


def form_function(z, ib: InteriorBallistics):
    """Burnt fraction psi(z) (geometric law). psi = 1 exactly once the grain has burnt out."""
    first = ib.form_kappa * z * (1 + ib.form_lambda * z + ib.form_mu * z ** 2)
    if ib.second_phase_z_k is None:
        return ca.if_else(z < 1, first, 1.0)
    second = ib.second_phase_chi * z * (1 + ib.second_phase_lambda * z)
    return ca.if_else(z < 1, first, ca.if_else(z < ib.second_phase_z_k, second, 1.0))


def burnt_out_z(ib: InteriorBallistics) -> float:
    """Relative burnt thickness at which burning stops (1, or z_k for a perforated grain)."""
    return 1.0 if ib.second_phase_z_k is None else ib.second_phase_z_k


def burn_rate(z, p, ib: InteriorBallistics):
    """dz/dt = p^nu / I_e while the grain burns (geometric burning law)."""
    return ca.if_else(z < burnt_out_z(ib), ca.fmax(p, 0) ** ib.burn_exponent / ib.burn_coefficient, 0.0)


def free_volume(psi, travel, ib: InteriorBallistics):
    """Gas volume W_psi + S l with the Noble-Abel covolume (m^3)."""
    w_psi = (ib.chamber_volume_m3 - ib.charge_mass_kg / ib.propellant_density_kg_m3 * (1 - psi)
             - ib.covolume_m3_kg * ib.charge_mass_kg * psi)
    return w_psi + ib.bore_area_m2 * travel


def mean_pressure(z, velocity, travel, ib: InteriorBallistics):
    """Space-mean pressure from Resal's energy equation (Pa)."""
    psi = form_function(z, ib)
    energy = (ib.propellant_force_J_kg * ib.charge_mass_kg * psi
              - (ib.adiabatic_index - 1) * phi(ib) * ib.projectile_mass_kg * velocity ** 2 / 2)
    return energy / free_volume(psi, travel, ib)


def base_pressure(p_mean, ib: InteriorBallistics):
    """Pressure on the projectile base (Lagrange gradient): p / (1 + omega / (3 phi_1 q))."""
    return p_mean / (1 + ib.charge_mass_kg / (3 * ib.secondary_work_phi1 * ib.projectile_mass_kg))


def breech_pressure(p_mean, ib: InteriorBallistics):
    """Pressure on the breech face (Lagrange gradient), the p(t) of the paper's eq. (24)."""
    return base_pressure(p_mean, ib) * (1 + ib.charge_mass_kg / (2 * ib.secondary_work_phi1 * ib.projectile_mass_kg))


def local_pressure(x_from_base, p_mean, travel, ib: InteriorBallistics):
    """Lagrange parabola p(x) = p_base [1 + omega/(2 phi_1 q) (1 - xi^2)] at a bore station.

    ``x_from_base`` is measured along the bore from the projectile's seated base (like the gas-port
    travel); xi = (l_0 + x)/(l_0 + l) with the reduced chamber length l_0 = W_0 / S.
    """
    l0 = ib.chamber_volume_m3 / ib.bore_area_m2
    xi = (l0 + x_from_base) / (l0 + travel)
    ratio = ib.charge_mass_kg / (2 * ib.secondary_work_phi1 * ib.projectile_mass_kg)
    return base_pressure(p_mean, ib) * (1 + ratio * (1 - xi ** 2))


def gas_RT(z, velocity, travel, ib: InteriorBallistics):
    """R T of the powder gas in the bore (J/kg), from the Noble-Abel state p (W_psi + S l) = omega psi R T."""
    psi = form_function(z, ib)
    return mean_pressure(z, velocity, travel, ib) * free_volume(psi, travel, ib) / (ib.charge_mass_kg * ca.fmax(psi, 1e-12))


def projectile_acceleration(p_mean, ib: InteriorBallistics):
    """dv/dt = S p / (phi q)."""
    return ib.bore_area_m2 * p_mean / (phi(ib) * ib.projectile_mass_kg)


def bore_resistance(p_mean, ib: InteriorBallistics):
    """Axial force of the bore on the projectile (engraving, friction), N, reacting forward on the barrel.

    The projectile obeys q dv/dt = S p_base - F_r. With phi_1 q dv/dt = S p_base this gives
    F_r = (phi_1 - 1) q dv/dt: the secondary work of phi_1 read as bore resistance, so that the
    barrel's impulse over the in-bore period equals the momentum q v + omega v / 2 of projectile
    and gas (Lagrange's linear gas-velocity profile).
    """
    return (ib.secondary_work_phi1 - 1) * ib.projectile_mass_kg * projectile_acceleration(p_mean, ib)


def barrel_force_in_bore(p_mean, ib: InteriorBallistics):
    """Rearward gas force on the barrel while the projectile is in the bore: S p_breech - F_r (eq. 24)."""
    return ib.bore_area_m2 * breech_pressure(p_mean, ib) - bore_resistance(p_mean, ib)


def start_psi(pressure, ib: InteriorBallistics) -> float:
    """Burnt fraction that makes a constant-volume pressure ``pressure`` (classical start, A.3).

    From p (W_0 - (omega/delta)(1 - psi) - b omega psi) = f omega psi:
    psi = (1/Delta - 1/delta) / (f/p + b - 1/delta), Delta = omega / W_0.
    """
    loading = ib.charge_mass_kg / ib.chamber_volume_m3
    rho = ib.propellant_density_kg_m3
    return (1 / loading - 1 / rho) / (ib.propellant_force_J_kg / pressure + ib.covolume_m3_kg - 1 / rho)


def z_from_psi(psi: float, ib: InteriorBallistics) -> float:
    """Invert the first-phase form function psi(z) = kappa z (1 + lambda z + mu z^2) by Newton's method
    (CasADi expressions too: unrolled, its derivative is the implicit-function one at convergence)."""
    z = psi / ib.form_kappa
    for _ in range(50):
        val = ib.form_kappa * z * (1 + ib.form_lambda * z + ib.form_mu * z ** 2) - psi
        der = ib.form_kappa * (1 + 2 * ib.form_lambda * z + 3 * ib.form_mu * z ** 2)
        step = val / der
        z -= step
        if not isinstance(step, ca.SX) and abs(step) < 1e-15:  # symbolic (a sensitivity study): all 50 steps
            break
    return z


def initial_z(ib: InteriorBallistics) -> float:
    """z at t = 0: from the igniter pressure if given, else the classical start at p_0."""
    p_start = ib.ignition_pressure_Pa if ib.ignition_pressure_Pa is not None else ib.shot_start_pressure_Pa
    return z_from_psi(start_psi(p_start, ib), ib)


def released_energy(z, ib: InteriorBallistics):
    """Energy released by the burnt propellant, f omega psi / (k - 1) (J), for the energy balance."""
    return ib.propellant_force_J_kg * ib.charge_mass_kg * form_function(z, ib) / (ib.adiabatic_index - 1)


def gas_internal_energy(z, velocity, travel, ib: InteriorBallistics):
    """Internal energy of the Noble-Abel gas, p (W_psi + S l) / (k - 1) (J)."""
    psi = form_function(z, ib)
    return mean_pressure(z, velocity, travel, ib) * free_volume(psi, travel, ib) / (ib.adiabatic_index - 1)


@dataclass(frozen=True, kw_only=True)
class AfterEffect:
    """Bravin's law for the period of after-effect (paper eqs. 25-28)."""

    gas_velocity_coefficient: float = param(
        unit="-", doc="beta: total gas momentum = beta omega v_0 (SAAMI rifle factor 1.75)", gt=0.5, le=3.0)
    end_pressure_Pa: float = param(unit="Pa", doc="p_0tau: breech pressure that ends the after-effect (eq. 28)", gt=0, le=1e8)


def bravin_coefficient(p00, v_muzzle, ib: InteriorBallistics, ae: AfterEffect):
    """Bravin coefficient b (1/s) from the muzzle state.

    The barrel's after-effect impulse S p00 / b (eq. 27 with tau -> infinity) must equal the gas
    momentum gained after shot exit, (beta - 0.5) omega v_0, since at exit the gas carries
    omega v_0 / 2 (Lagrange) and finally beta omega v_0. Hence b = S p00 / ((beta - 0.5) omega v_0).
    """
    return ib.bore_area_m2 * p00 / ((ae.gas_velocity_coefficient - 0.5) * ib.charge_mass_kg * v_muzzle)


def after_effect_duration(p00, b, ae: AfterEffect):
    """tau = ln(p00 / p_0tau) / b (eq. 28), s."""
    return ca.log(p00 / ae.end_pressure_Pa) / b


def after_effect_impulse(p00, b, tau, ib: InteriorBallistics):
    """I_02 = S p00 (1 - exp(-b tau)) / b (eq. 27), N s."""
    return ib.bore_area_m2 * p00 * (1 - ca.exp(-b * tau)) / b
