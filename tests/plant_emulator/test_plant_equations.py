"""Each plant equation against hand-worked values."""

from __future__ import annotations

import math

import pytest

from hal.calibration import AxisCalibration
from plant_emulator import cylinder as cyl
from plant_emulator.friction import lugre, steady_state_friction_N, stribeck_N
from plant_emulator.model import AxisPlant
from plant_emulator.params import load_plant_params
from plant_emulator.sensors import rc_filter_rate_rad_s
from plant_emulator.valve import effective_opening, null_leakage_split, orifice_flow, play, port_flows

K = 2.0e-7  # m^3/s/sqrt(Pa)
PS, PT = 7.0e6, 0.0
TINY = 1.0  # transition^2 = 1 Pa^2: pure turbulent orifice for hand values


def test_areas_hand_values():
    a_h, a_r = cyl.areas_m2(0.0381, 0.0159)
    assert a_h == pytest.approx(1.140092e-3, rel=1e-6)  # pi/4 * 38.1 mm^2
    assert a_r == pytest.approx(1.140092e-3 - 1.985565e-4, rel=1e-6)


def test_orifice_flow_positive_spool():
    # x_s = 0.5, p_h = 3 MPa, p_r = 4 MPa: Q_h = K x sqrt(Ps - p_h) = 1e-7 * 2000, Q_r = K x sqrt(p_r - Pt)
    qh, qr = port_flows(0.5, 3.0e6, 4.0e6, K, PS, PT, TINY)
    assert qh == pytest.approx(1.0e-7 * 2000.0, rel=1e-9)
    assert qr == pytest.approx(1.0e-7 * 2000.0, rel=1e-9)


def test_orifice_flow_negative_spool():
    # x_s = -0.5, p_h = 1 MPa, p_r = 3 MPa: Q_h = K x sqrt(p_h - Pt) = -1e-7*1000, Q_r = K x sqrt(Ps - p_r)
    qh, qr = port_flows(-0.5, 1.0e6, 3.0e6, K, PS, PT, TINY)
    assert qh == pytest.approx(-1.0e-7 * 1000.0, rel=1e-9)
    assert qr == pytest.approx(-1.0e-7 * 2000.0, rel=1e-9)


def test_orifice_signed_sqrt_backflow():
    # x_s > 0 but p_h above supply (deceleration): flow reverses, sqrt of the signed difference kept signed
    qh, _ = port_flows(0.5, 8.0e6, 4.0e6, K, PS, PT, TINY)
    assert qh == pytest.approx(-1.0e-7 * 1000.0, rel=1e-9)


def test_orifice_laminar_region_and_transition():
    pt = 2.0e5
    # far above the transition: turbulent within 0.2 %
    q = orifice_flow(K, 4.0e6, pt * pt)
    assert q == pytest.approx(K * 2000.0, rel=2e-3)
    # far below: laminar, Q = K dp / sqrt(p_t)
    q = orifice_flow(K, 1.0e3, pt * pt)
    assert q == pytest.approx(K * 1.0e3 / math.sqrt(pt), rel=1e-4)
    assert orifice_flow(K, 0.0, pt * pt) == 0.0
    assert orifice_flow(K, -1.0e3, pt * pt) == -orifice_flow(K, 1.0e3, pt * pt)


def test_spool_lap_and_saturation():
    assert effective_opening(0.03, 0.04, 1 / 0.96) == 0.0
    assert effective_opening(-0.04, 0.04, 1 / 0.96) == 0.0
    assert effective_opening(0.5, 0.04, 1 / 0.96) == pytest.approx(0.46 / 0.96)
    assert effective_opening(-0.5, 0.04, 1 / 0.96) == pytest.approx(-0.46 / 0.96)
    assert effective_opening(1.0, 0.04, 1 / 0.96) == pytest.approx(1.0)
    assert effective_opening(1.2, 0.04, 1 / 0.96) == 1.0


def test_torque_motor_play():
    h = 0.7e-3
    assert play(0.0, 0.5e-3, h) == 0.0  # inside the play: no change
    assert play(0.0, 2.0e-3, h) == pytest.approx(1.3e-3)  # dragged along
    assert play(1.3e-3, 1.0e-3, h) == pytest.approx(1.3e-3)  # reversal: held
    assert play(1.3e-3, 0.0, h) == pytest.approx(0.7e-3)
    y = play(0.0, 5e-3, h)
    assert play(y, 5e-3, h) == y  # idempotent


def test_continuity_hand_values():
    dph, dpr = cyl.continuity(0.1, 0.05, 1e-4, -5e-5, 1e-6, 1e9, 0.3, 1e-3, 8e-4, 5e-5, 5e-5)
    # head: 1e9 / (5e-5 + 1e-3*0.1) * (1e-4 - 1e-3*0.05 - 1e-6)
    assert dph == pytest.approx(1e9 / 1.5e-4 * 4.9e-5, rel=1e-12)
    # rod: 1e9 / (5e-5 + 8e-4*0.2) * (-5e-5 + 8e-4*0.05 + 1e-6)
    assert dpr == pytest.approx(1e9 / 2.1e-4 * -9e-6, rel=1e-12)


def test_pressure_limits():
    assert cyl.pressure_rate(0.0, -5.0, 0.0, 9e6) == 0.0
    assert cyl.pressure_rate(0.0, 5.0, 0.0, 9e6) == 5.0
    assert cyl.pressure_rate(9e6, 5.0, 0.0, 9e6) == 0.0
    assert cyl.pressure_rate(9e6, -5.0, 0.0, 9e6) == -5.0


def test_end_stops_push_back_only():
    assert cyl.end_stop_force_N(0.1, 1.0, 0.3, 1e8, 2e4) == 0.0
    assert cyl.end_stop_force_N(-1e-5, 0.0, 0.3, 1e8, 2e4) == pytest.approx(1e3)
    assert cyl.end_stop_force_N(0.3 + 1e-5, 0.0, 0.3, 1e8, 2e4) == pytest.approx(-1e3)
    assert cyl.end_stop_force_N(-1e-5, 1.0, 0.3, 1e8, 2e4) == 0.0  # leaving the stop fast: no adhesion


def test_hydraulic_natural_frequency_hand_value():
    a_h, a_r = 1e-3, 8e-4
    w = cyl.hydraulic_natural_frequency_rad_s(0.1, 0.3, a_h, a_r, 5e-5, 5e-5, 1e9, 20.0)
    assert w == pytest.approx(math.sqrt((1e9 * 1e-6 / 1.5e-4 + 1e9 * 6.4e-7 / 2.1e-4) / 20.0))


def test_plant_hydraulic_frequency_in_range():
    plant = AxisPlant(load_plant_params())
    f_Hz = plant.hydraulic_natural_frequency_rad_s() / (2 * math.pi)
    print(f"hydraulic natural frequency at mid-stroke: {f_Hz:.1f} Hz")
    assert 50.0 <= f_Hz <= 150.0


def test_null_pressures_balance_the_area_ratio():
    p = load_plant_params()
    plant = AxisPlant(p)
    ph, pr = plant.null_pressures_Pa()
    assert ph * plant.head_area_m2 == pytest.approx(pr * plant.rod_side_area_m2, rel=1e-9)
    assert ph + pr == pytest.approx(p.oil.supply_pressure_Pa + p.oil.tank_pressure_Pa)
    assert null_leakage_split(1e-3, 8e-4, 7e6, 0.0, False) == 0.5
    # and the rates vanish there: the axis holds at zero current
    d = plant.derivatives(0.0, plant.state, 0.0)
    assert abs(d[1]) < 1e-9 and abs(d[2]) < 1e-3 and abs(d[3]) < 1e-3


def test_friction_equations():
    assert stribeck_N(0.0, 150.0, 350.0, 100.0) == 350.0
    assert stribeck_N(0.01, 150.0, 350.0, 100.0) == pytest.approx(150.0 + 200.0 * math.exp(-1.0))
    # steady state of the bristle: z = g/sigma0 sgn v, dz = 0 -> F = g + sigma2 v
    g = stribeck_N(0.05, 150.0, 350.0, 100.0)
    f, dz = lugre(0.05, g / 2e6, 150.0, 350.0, 100.0, 2e6, 2000.0, 150.0)
    assert dz == pytest.approx(0.0, abs=1e-15)
    assert f == pytest.approx(g + 150.0 * 0.05)
    assert steady_state_friction_N(-0.05, 150.0, 350.0, 0.01, 150.0) == pytest.approx(-(g + 7.5))


def test_sensor_quantisation_and_adc():
    cal = AxisCalibration(position_resolution_m=25e-6, pressure_full_scale_Pa=20e6, pressure_span_counts=4095)
    p = load_plant_params(None, ["sensors.pressure_noise_counts=0"])
    plant = AxisPlant(p)
    assert plant.calibration == cal
    s = list(plant.state)
    s[0], s[7], s[8] = 0.1 + 0.0124e-3, 7.0e6, 3.0e6
    plant.set_state(s)
    m = plant.measure()
    assert m.position_counts == 4000  # 0.1000124 m / 25 um = 4000.496 -> 4000
    assert m.p_head_counts == 1433  # 7 MPa * 4095 / 20 MPa = 1433.25
    assert m.p_rod_counts == 614  # 3 MPa -> 614.25
    assert m.position_valid and m.p_head_valid and m.p_rod_valid
    s[0] = 0.1 + 0.0126e-3
    plant.set_state(s)
    assert plant.measure().position_counts == 4001
    # the HAL conversion of these counts is the calibration's
    assert cal.position_m(4001) == pytest.approx(0.100025)
    assert cal.pressure_Pa(1433) == pytest.approx(1433 * 20e6 / 4095)


def test_adc_noise_is_about_half_an_lsb():
    plant = AxisPlant(load_plant_params(), seed=3)
    s = list(plant.state)
    s[7] = 5.0e6 + 0.3 * 20e6 / 4095  # between codes so the noise shows
    plant.set_state(s)
    counts = [plant.measure().p_head_counts for _ in range(4000)]
    mean = sum(counts) / len(counts)
    sd = math.sqrt(sum((c - mean) ** 2 for c in counts) / len(counts))
    assert abs(mean - 5.0e6 * 4095 / 20e6 - 0.3) < 0.05
    assert 0.4 < sd < 0.75  # 0.5 LSB noise plus quantisation


def test_rc_filter_rate():
    assert rc_filter_rate_rad_s(200.0) == pytest.approx(1256.637, rel=1e-6)
