"""Contact model against the independent quad/brentq reference and analytic limits.

Tolerances are the accuracy contract of `tj.DEFAULT_NODES` and
`tj.REFERENCE_NODES`: forces are compared relative to the normal force (the
load), the scale every wheel force is measured against; the torque relative
to load * radius. At a prescribed sinkage F_z is no scale (for snow at tiny
sinkage and a near-locked wheel it is ~0 or even negative while F_x is
several newtons), so there the errors are relative to the largest of
|F_x|, |F_y|, |F_z|. The default level is 1e-7 in float64 and 1e-4 in float32,
the reference grade 1e-10.
"""

import copy

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import reference as ref
import terrajax as tj
from contact_cases import (
    DEFAULT_TOL,
    FLOAT32_TOL,
    FORCES,
    PAPER_WHEEL,
    REFERENCE_TOL,
    REGOLITH,
    random_states,
    reference_batch,
    ref_soil,
    scale_errors,
    stack,
)


def _f32(tree):
    return jax.tree_util.tree_map(lambda x: np.asarray(x, np.float32), tree)


@pytest.fixture(scope="module")
def at_sinkage_cases():
    rng = np.random.default_rng(20061)
    soils, slip, beta, radius, width = random_states(rng, 240)
    # Sinkage log-uniform over h/r in [0.003, 0.6]: small sinkage is the hard end.
    sinkage = radius * np.exp(rng.uniform(np.log(0.003), np.log(0.6), len(soils)))
    theirs = reference_batch(ref.forces_at_sinkage, soils, radius, width, sinkage, slip, beta)
    theirs["scale"] = np.max([np.abs(theirs[k]) for k in FORCES[:3]], axis=0)
    return soils, slip, beta, radius, width, sinkage, theirs


def test_presets_match_reference_soils():
    # The reference carries its own copy of the presets, typed from SPEC §1.
    for name in tj.soils.names():
        ours = tj.soils.get(name).as_dict()
        theirs = ref_soil(name)
        for k, v in theirs.items():
            assert ours[k] == pytest.approx(v, rel=1e-12), (name, k)


@pytest.mark.parametrize(
    "nodes, tol", [(tj.DEFAULT_NODES, DEFAULT_TOL), (tj.REFERENCE_NODES, REFERENCE_TOL)]
)
def test_forces_at_sinkage_match_reference_float64(at_sinkage_cases, nodes, tol):
    soils, slip, beta, radius, width, sinkage, theirs = at_sinkage_cases
    ours = tj.forces_at_sinkage(
        stack(soils), tj.Wheel(radius=radius, width=width), sinkage, slip, beta, nodes=nodes
    )
    assert ours.drawbar_pull.dtype == jnp.float64
    for k, e in scale_errors(ours, theirs, radius, theirs["scale"]).items():
        assert e.max() <= tol, (k, e.max(), int(e.argmax()))
    for k in ("theta_f", "theta_r", "theta_m"):
        np.testing.assert_allclose(getattr(ours, k), theirs[k], rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("nodes", [tj.DEFAULT_NODES, 12, tj.REFERENCE_NODES])
def test_the_two_panel_layouts_give_the_same_integrals(at_sinkage_cases, nodes):
    """All four forces summed over rear and front panels apart and over both
    concatenated (the derivatives' layout) are the same sums in another order:
    equal to rounding, 1e-13 of each state's force scale."""
    soils, slip, beta, radius, width, sinkage, theirs = at_sinkage_cases
    wheel = tj.Wheel(radius=radius, width=width)
    apart, one = (
        tj.kernels.contact_integrals(
            stack(soils),
            wheel,
            sinkage,
            slip,
            beta,
            9.80665,
            nodes=nodes,
            concatenate_panels=concatenated,
        )
        for concatenated in (False, True)
    )
    scale = np.asarray(theirs["scale"])
    for k in ("drawbar_pull", "side_force", "normal_force"):
        assert np.max(np.abs(np.asarray(one[k]) - np.asarray(apart[k])) / scale) <= 1e-13, k
    torque = np.abs(np.asarray(one["torque"]) - np.asarray(apart["torque"]))
    assert np.max(torque / (scale * np.asarray(radius))) <= 1e-13
    normal = [
        tj.kernels.contact_integrals(
            stack(soils),
            wheel,
            sinkage,
            slip,
            beta,
            9.80665,
            nodes=nodes,
            normal_only=True,
            concatenate_panels=concatenated,
        )["normal_force"]
        for concatenated in (False, True)
    ]
    for n in normal:  # F_z alone, either layout: the same sums again
        assert np.max(np.abs(np.asarray(n) - np.asarray(apart["normal_force"])) / scale) <= 1e-13


# States of the envelope beyond the default level before session 20 (docs/model.md,
# "A wider scan"; found by `scripts/envelope_scan.py`, seeds 1-6): SciPy put them
# at 1.6e-7 to 2.7e-6 of the load with three rear panels and ungraded inner
# panels. Braking; most with a j_x root that makes one panel hard: just above
# theta_r or just below theta_f, where the stress is singular (a crowded inner
# panel, 15-2000 times wider than its distance to that end), at a near-double
# root that ends a wide rear panel 0, or just below theta_m (a wide middle
# panel); one near-locked, with a thin longitudinal and a thicker lateral shear
# layer at theta_f, whose front cuts are 10x apart.
_SOIL_2399 = dict(
    c=4123.227971063017, phi=0.5252569582637757, kc=8689.277805906477, kphi=291432.8942537559,
    n=0.6114209918086407, kx0=0.025307710300053486, kx1=0.013296615426483272,
    ky0=0.042458436630925495, ky1=0.03733527025590868, rho=1717.722195330285,
    a0=0.7307644620244903, a1=-0.13955336860189776, lam=0.970637832096913,
)  # fmt: skip
_SOIL_7055 = dict(
    c=3863.3166878324273, phi=0.7221550854365463, kc=6887.817862194432, kphi=1745009.226056712,
    n=0.8454892057616115, kx0=0.006237220082080261, kx1=0.01291018958744742,
    ky0=0.033244472836933846, ky1=0.03912502124353764, rho=1881.5312175454671,
    a0=0.3866118922027635, a1=0.14848368576588472, lam=0.9206106208878807,
)  # fmt: skip
_SOIL_2477 = dict(
    c=4159.791673376866, phi=0.40954631716758816, kc=3946.353402573235, kphi=1098355.2954148427,
    n=0.6064686376265348, kx0=0.02248434303071616, kx1=0.004292317047959948,
    ky0=0.013133332116952168, ky1=0.046754811611369046, rho=1551.171105680739,
    a0=0.6881636108522124, a1=0.0857974833617437, lam=0.5985841034211045,
)  # fmt: skip
_SOIL_13745 = dict(
    c=4349.23007170696, phi=0.7435369809889351, kc=10426.262763342267, kphi=466400.98448819603,
    n=1.066409016593696, kx0=0.005902830427268989, kx1=0.015261750527896035,
    ky0=0.04338351055866964, ky1=0.031462206812619894, rho=1581.3323273449678,
    a0=0.16866449988398757, a1=-0.042276732379804866, lam=0.9761559034765958,
)  # fmt: skip
HARD_STATES = {
    # id: (preset name or soil fields, slip, slip_angle, radius, width, sinkage)
    "crowded-clay": ("wong-clayey-soil", -0.0779283, -0.1734861, 0.4488639, 0.1788880, 0.1135432),
    "crowded-snow": ("wong-snow-us", -0.0862526, -0.2924988, 0.3055200, 0.1710214, 0.0820860),
    "crowded-clay-2": ("wong-clayey-soil", -0.1349766, 0.1092792, 0.2258033, 0.1729442, 0.0957335),
    "crowded-snow-2": ("wong-snow-us", -0.1440032, -0.3013652, 0.4026054, 0.0716182, 0.1772859),
    "crowded-random": (_SOIL_2477, -0.0798412, -0.6096320, 0.2563351, 0.1685070, 0.0738172),
    "near-double-root": (_SOIL_7055, -0.1515528, 0.2163769, 0.4868974, 0.1948466, 0.2806225),
    "root-below-theta-m": (_SOIL_2399, -0.4391542, -0.5070640, 0.4764574, 0.1676491, 0.2651497),
    "root-below-theta-f": ("wong-clayey-soil", -0.2024866, 0.98769, 0.1723274, 0.0537418, 0.035088),
    "two-front-layers": (_SOIL_13745, -0.9989641, -0.0269463, 0.4197776, 0.0855116, 0.0243093),
}  # fmt: skip


@pytest.mark.parametrize("state", HARD_STATES.values(), ids=HARD_STATES.keys())
def test_hard_panels_keep_the_default_level(state):
    soil, slip, beta, radius, width, sinkage = state
    theirs_soil, our_soil = (
        (ref_soil(soil), tj.soils.get(soil)) if isinstance(soil, str) else (soil, tj.Soil(**soil))
    )
    theirs = ref.forces_at_sinkage(theirs_soil, radius, width, sinkage, slip, beta)
    ours = tj.forces_at_sinkage(our_soil, tj.Wheel(radius=radius, width=width), sinkage, slip, beta)
    scale = max(abs(theirs[k]) for k in FORCES[:3])
    for k, e in scale_errors(ours, theirs, radius, scale).items():
        assert e <= DEFAULT_TOL, (k, e)


_SOIL_509 = dict(
    c=4809.349791, phi=0.2108396, kc=4181.1943831, kphi=539423.8423792, n=1.2706602,
    kx0=0.0078811, kx1=0.0092401, ky0=0.0255524, ky1=0.0334345, rho=1883.9935124,
    a0=0.6666676, a1=0.1638532, lam=0.7937554,
)  # fmt: skip
_SOIL_621 = dict(
    c=3093.2827289, phi=0.5303109, kc=2087.9794876, kphi=375961.130664, n=0.8898549,
    kx0=0.0367994, kx1=0.0044066, ky0=0.0126031, ky1=0.0256299, rho=1285.5124746,
    a0=0.5914551, a1=-0.0728456, lam=0.3328567,
)  # fmt: skip
_SOIL_3617 = dict(
    c=733.8488652, phi=0.6529424, kc=12003.6680427, kphi=274850.1389934, n=0.864073,
    kx0=0.0282212, kx1=0.0025447, ky0=0.0052782, ky1=0.0055117, rho=1367.8024693,
    a0=0.8556395, a1=-0.0251662, lam=0.2539459,
)  # fmt: skip
_SOIL_31_7790 = dict(
    c=4674.2849185, phi=0.4661538, kc=6275.4543052, kphi=1747751.3631154, n=1.481715,
    kx0=0.0065706, kx1=0.0082005, ky0=0.0173064, ky1=0.032154, rho=1368.3278857,
    a0=0.6412764, a1=0.0440332, lam=0.6853242,
)  # fmt: skip
_SOIL_34_1280 = dict(
    c=2735.0151282, phi=0.3236025, kc=7744.9424373, kphi=1660032.6767363, n=0.820248,
    kx0=0.0070852, kx1=0.007797, ky0=0.0422842, ky1=0.0491846, rho=1749.739137,
    a0=0.565423, a1=-0.0258738, lam=0.6901589,
)  # fmt: skip
_SOIL_11_5681 = dict(
    c=3641.7337006, phi=0.3423345, kc=12427.5806745, kphi=514700.9315729, n=0.7533203,
    kx0=0.0056185, kx1=0.0449439, ky0=0.0163549, ky1=0.0041816, rho=1599.875443,
    a0=0.8343881, a1=-0.0075417, lam=0.6469767,
)  # fmt: skip
#: Braking states whose first j_x root lies `offset` above the slip that puts it
#: at theta_r (a review's slip scan, session 21): (soil, h/r, radius, slip angle, offset).
ROOT_AT_THETA_R = {
    # n = 0.5: the branch point's hardest case; the root 1e-13 to 1e-4 of the
    # rear region above theta_r (9.7e-7 of the load before).
    "clay-1e-13": ("wong-clayey-soil", 0.0271, 0.45, 0.0174533, 1e-13),
    "clay-7.5e-9": ("wong-clayey-soil", 0.0271, 0.45, 0.0174533, 7.5e-9),
    "clay-1.2e-6": ("wong-clayey-soil", 0.0271, 0.45, 0.0174533, 1.2e-6),
    "clay-3e-5": ("wong-clayey-soil", 0.0271, 0.45, 0.0174533, 3e-5),
    # The split's upper part ends at the other root (2.7e-6 before).
    "upper-part-ends-at-a-root": (_SOIL_509, 0.5565622, 0.4528436, 0.0174533, 1e-4),
    # F_y where the u^2 rule was worse than none (1.5e-7 before).
    "side-force": (_SOIL_621, 0.2445551, 0.2377459, -1.0471976, 1e-5),
    # Two roots next to theta_r (`envelope_scan.py --roots`, seed 8, #3617): the
    # split went between them, not into the wide panel above (8.2e-6 before).
    "two-roots-at-theta-r": (_SOIL_3617, 0.0049042, 0.428708, 0.6546833, 1e-10),
    # `envelope_scan.py --roots`, seeds 11-40, session 22: n = 1.48, a panel 110x
    # wider than its distance to theta_r under u^3 (1.2e-5 before) ...
    "u3-at-high-n": (_SOIL_31_7790, 0.597557, 0.488666, 0.6556307, 1e-6),
    # ... n = 0.82 (2.2e-6 before) ...
    "u3-at-n-0.82": (_SOIL_34_1280, 0.5484598, 0.3680746, 0.3602017, 1e-3),
    # ... and one root next to the region's lower third, which was the other cut:
    # panel 0 ended 0.08 of its width below the root (9.5e-7 before).
    "root-next-to-a-third": (_SOIL_11_5681, 0.5887075, 0.3206475, 0.0720019, -1e-13),
    # Shallow in cohesive soil: the polynomial cosine's error at 0 (1.2e-7 before).
    "shallow-cohesive": ("wong-snow-us", 0.0032241, 0.3013677, 0.0, 1e-4),
}  # fmt: skip


_SOIL_1523 = dict(
    c=2962.1874208, phi=0.7267329, kc=14019.5474708, kphi=241430.6593223, n=0.8242348,
    kx0=0.010546, kx1=0.0121272, ky0=0.0322079, ky1=0.0365498, rho=1155.0769916,
    a0=0.3713328, a1=0.0922425, lam=0.8028931,
)  # fmt: skip


_SOIL_12_14678 = dict(
    c=4784.4343244, phi=0.7410817, kc=13722.1828618, kphi=241886.9533259, n=0.8895684,
    kx0=0.0057006, kx1=0.0098234, ky0=0.0447478, ky1=0.0281391, rho=1602.3522498,
    a0=0.1034127, a1=0.0458406, lam=0.8296654,
)  # fmt: skip
_SOIL_18_16991 = dict(
    c=3519.3468654, phi=0.6925169, kc=14105.8984468, kphi=1849487.3575221, n=1.1252188,
    kx0=0.0062635, kx1=0.0371063, ky0=0.0406731, ky1=0.0383676, rho=1198.7660632,
    a0=0.2109316, a1=-0.0587027, lam=0.734359,
)  # fmt: skip
#: Braking states whose j_x root lies just below theta_f, s = cos(theta_f) - 1 +
#: offset: (soil, h/r, radius, width, slip angle, offset).
ROOT_BELOW_THETA_F = {
    # A review's slip scan (session 21): front cuts ~5x apart, where the power
    # rule 1 - (1 - u)^2 took panels only ~4x wider than their distance to
    # theta_f (2.8e-7 of the load; plain Gauss-Legendre 1e-9 there).
    "review-1e-13": (_SOIL_1523, 0.44090873, 0.3907898, 0.15, 0.0, 1e-13),
    "review-1e-5": (_SOIL_1523, 0.44090873, 0.3907898, 0.15, 0.0, 1e-5),
    # `envelope_scan.py --roots` (session 22): cuts 7.5x apart, where the power
    # rule left 1.9e-7 ...
    "ratio-7.5": (_SOIL_12_14678, 0.2042318, 0.4901972, 0.2262613, 0.1287805, 1e-7),
    # ... and 5x apart, where plain Gauss-Legendre left 1.1e-7.
    "ratio-5": (_SOIL_18_16991, 0.5408139, 0.4648554, 0.0602954, -0.0438976, 1e-5),
}  # fmt: skip


@pytest.mark.parametrize("state", ROOT_BELOW_THETA_F.values(), ids=ROOT_BELOW_THETA_F.keys())
def test_a_root_just_below_theta_f_keeps_the_default_level(state):
    """The widest inner front panel is several times wider than its distance to
    theta_f; the sinh-graded rules (`graded_front_rules`, session 22) keep these
    states at 1e-9 to 1e-8 of the load (measured), within the default level."""
    soil, ratio, radius, width, beta, offset = state
    slip = (1 - ratio) - 1 + offset
    theirs = ref.forces_at_sinkage(soil, radius, width, ratio * radius, slip, beta)
    ours = tj.forces_at_sinkage(
        tj.Soil(**soil), tj.Wheel(radius=radius, width=width), ratio * radius, slip, beta
    )
    scale = max(abs(theirs[k]) for k in FORCES[:3])
    for k, e in scale_errors(ours, theirs, radius, scale).items():
        assert e <= DEFAULT_TOL, (k, e)


@pytest.mark.parametrize("state", ROOT_AT_THETA_R.values(), ids=ROOT_AT_THETA_R.keys())
def test_a_root_next_to_theta_r_keeps_both_levels(state):
    soil, ratio, radius, beta, offset = state
    theirs_soil, our_soil = (
        (ref_soil(soil), tj.soils.get(soil)) if isinstance(soil, str) else (soil, tj.Soil(**soil))
    )
    # j_x = 0 at theta_r where 1 + s = (sin theta_f - sin theta_r) / (theta_f - theta_r).
    theta_f, theta_r = np.arccos(1 - ratio), -np.arccos(1 - float(our_soil.lam) * ratio)
    slip = (np.sin(theta_f) - np.sin(theta_r)) / (theta_f - theta_r) - 1 + offset
    width, sinkage = 0.15, ratio * radius
    theirs = ref.forces_at_sinkage(theirs_soil, radius, width, sinkage, slip, beta)
    scale = max(abs(theirs[k]) for k in FORCES[:3])
    wheel = tj.Wheel(radius=radius, width=width)
    for nodes, tol in ((tj.DEFAULT_NODES, DEFAULT_TOL), (tj.REFERENCE_NODES, REFERENCE_TOL)):
        ours = tj.forces_at_sinkage(our_soil, wheel, sinkage, slip, beta, nodes=nodes)
        for k, e in scale_errors(ours, theirs, radius, scale).items():
            assert e <= tol, (nodes, k, e)


#: States where the reference grade was beyond its 1e-10 (session 22): (soil,
#: radius, width, sinkage, slip, slip angle). Full precision: the j_x roots move
#: with the last digits.
REFERENCE_GRADE_STATES = {
    # Two rear roots at h/r 0.57 (a review's slip window): from the cubic's start
    # four Newton steps left them 0.013 and 0.023 rad off (3.7e-8 of the load).
    "deep-rear-roots": (
        dict(
            c=4795.181278697375, phi=0.6195481952056909, kc=19029.588578835202,
            kphi=978015.0449541333, n=1.2836037185180804, kx0=0.030071499928841686,
            kx1=0.022397168872264006, ky0=0.047940325909837586, ky1=0.0027073589698366598,
            rho=1780.9312967722567, a0=0.5194078903404449, a1=-0.11481339393669848,
            lam=0.5273455207119639,
        ),
        0.4488629041366206, 0.12782939821126732, 0.2547259482723909,
        -0.15789600587658034, 0.4892937259976575,
    ),
    # The same at h/r 0.53 (8.3e-9).
    "deep-rear-roots-2": (
        dict(
            c=2738.1287504460606, phi=0.5105858893039276, kc=11794.938173825409,
            kphi=1927823.5998176886, n=1.2905448003704278, kx0=0.01772401860646789,
            kx1=0.03656052110857252, ky0=0.04496561672931205, ky1=0.019578927998363922,
            rho=1962.7727593413194, a0=0.4469409820159833, a1=0.12717883831990162,
            lam=0.5180946217478922,
        ),
        0.32491869233914616, 0.05628645760277258, 0.1723065554869186,
        -0.1463891470131342, 0.008726646259971648,
    ),
    # s = -h/r: a j_x root 1e-15 below theta_f. SciPy's quad failed on the
    # breakpoints there (5.5e-6 off; `reference.breakpoints` now drops them);
    # the kernel agreed with a dense quadrature all along.
    "root-at-theta-f": (
        "wong-clayey-soil", 0.11041435551376164, 0.292641463389795,
        0.006850058163695715 * 0.11041435551376164, -0.00685005816369566, 0.2901898648924885,
    ),
}  # fmt: skip


@pytest.mark.parametrize(
    "state", REFERENCE_GRADE_STATES.values(), ids=REFERENCE_GRADE_STATES.keys()
)
def test_the_reference_grade_where_the_roots_are_hard_to_place(state):
    soil, radius, width, sinkage, slip, beta = state
    theirs_soil, our_soil = (
        (ref_soil(soil), tj.soils.get(soil)) if isinstance(soil, str) else (soil, tj.Soil(**soil))
    )
    theirs = ref.forces_at_sinkage(theirs_soil, radius, width, sinkage, slip, beta)
    scale = max(abs(theirs[k]) for k in FORCES[:3])
    ours = tj.forces_at_sinkage(
        our_soil, tj.Wheel(radius=radius, width=width), sinkage, slip, beta,
        nodes=tj.REFERENCE_NODES,
    )  # fmt: skip
    for k, e in scale_errors(ours, theirs, radius, scale).items():
        assert e <= REFERENCE_TOL, (k, e)


def test_forces_at_sinkage_float32(at_sinkage_cases):
    soils, slip, beta, radius, width, sinkage, theirs = at_sinkage_cases
    ours = tj.forces_at_sinkage(
        _f32(stack(soils)),
        _f32(tj.Wheel(radius=radius, width=width)),
        *_f32((sinkage, slip, beta)),
    )
    assert ours.drawbar_pull.dtype == jnp.float32
    for k, e in scale_errors(ours, theirs, radius, theirs["scale"]).items():
        assert e.max() <= FLOAT32_TOL, (k, e.max())


@pytest.fixture(scope="module")
def load_cases():
    rng = np.random.default_rng(7)
    soils, slip, beta, radius, width = random_states(rng, 60)
    capacity = np.array(
        [ref.max_load(d, r, b, s, bt) for d, r, b, s, bt in zip(soils, radius, width, slip, beta)]
    )
    # Loads from 1 N to 95 % of what the wheel carries, log-uniform.
    load = np.exp(rng.uniform(0.0, np.log(0.95 * capacity)))
    theirs = reference_batch(ref.wheel_forces, soils, radius, width, load, slip, beta)
    return soils, slip, beta, radius, width, load, theirs


@pytest.mark.parametrize(
    "nodes, tol", [(tj.DEFAULT_NODES, DEFAULT_TOL), (tj.REFERENCE_NODES, REFERENCE_TOL)]
)
def test_wheel_forces_match_reference(load_cases, nodes, tol):
    soils, slip, beta, radius, width, load, theirs = load_cases
    ours = tj.wheel_forces(
        stack(soils), tj.Wheel(radius=radius, width=width), load, slip, beta, nodes=nodes
    )
    assert np.all(np.asarray(ours.status) == tj.RESULTS.successful)
    for k, e in scale_errors(ours, theirs, radius).items():
        assert e.max() <= tol, (k, e.max())
    np.testing.assert_allclose(ours.sinkage, theirs["sinkage"], rtol=tol)
    # F_z meets the load to the solve's own residual tolerance.
    np.testing.assert_allclose(
        ours.normal_force, load, rtol=tj.residual_tolerance(jnp.float64, nodes)
    )


def test_wheel_forces_float32(load_cases):
    soils, slip, beta, radius, width, load, theirs = load_cases
    ours = tj.wheel_forces(
        _f32(stack(soils)), _f32(tj.Wheel(radius=radius, width=width)), *_f32((load, slip, beta))
    )
    assert ours.sinkage.dtype == jnp.float32
    assert np.all(np.asarray(ours.status) == tj.RESULTS.successful)
    for k, e in scale_errors(ours, theirs, radius).items():
        assert e.max() <= FLOAT32_TOL, (k, e.max())


def test_large_batches_are_blocked_without_changing_results():
    """More states than one block (tj.CHUNK_STATES): mapped block by block, padded at
    the end. On the fine solve (the reference grade here) each state equals its own
    unblocked evaluation to rounding. At the default level one call of more than a
    block runs the moved solve (terrajax._moved_root), within 1e-8 of the load of
    the fine solve that a small batch runs."""
    n = tj.CHUNK_STATES + 37
    rng = np.random.default_rng(3)
    load, slip, beta = rng.uniform(10, 80, n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    idx = np.array([0, 1, tj.CHUNK_STATES - 1, tj.CHUNK_STATES, n - 1])
    kernel = tj.jit(tj.kernels.wheel_forces, static_argnames=("nodes",))
    for nodes, tol in ((tj.REFERENCE_NODES, 1e-13), (tj.DEFAULT_NODES, 1e-8)):
        big = kernel(REGOLITH, PAPER_WHEEL, load, slip, beta, tj.EARTH, nodes=nodes)
        small = kernel(
            REGOLITH, PAPER_WHEEL, load[idx], slip[idx], beta[idx], tj.EARTH, nodes=nodes
        )
        for k in FORCES:
            gap = np.abs(np.asarray(getattr(big, k))[idx] - np.asarray(getattr(small, k)))
            assert np.all(gap <= tol * load[idx]), (nodes, k)
        np.testing.assert_allclose(np.asarray(big.sinkage)[idx], small.sinkage, rtol=tol)


def test_concrete_batches_run_padded_to_shared_sizes(throughput_tier):
    """Concrete calls run as a flat batch padded to a few sizes (`terrajax._buckets`), the
    padding a copy of the last state: batches of 1, 7 and 199 states share the 256-state
    compilation and give bitwise the results of the same states in a 200-state call;
    per-state soil or wheel fields share one compilation whichever vary; the padding
    never changes a status or raises; results agree with the unpadded kernel to
    rounding (XLA vectorises other shapes differently)."""
    from terrajax import _wheel_forces  # private on purpose: the compiled kernel's cache size

    rng = np.random.default_rng(11)
    n = 200
    load, slip, beta = rng.uniform(10, 80, n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    whole = tj.wheel_forces(REGOLITH, PAPER_WHEEL, load, slip, beta)
    compiled = _wheel_forces.wheel_forces_jit._cache_size()
    for m in (1, 7, 199):
        part = tj.wheel_forces(REGOLITH, PAPER_WHEEL, load[:m], slip[:m], beta[:m])
        for k in part._fields:
            np.testing.assert_array_equal(getattr(part, k), np.asarray(getattr(whole, k))[:m], k)
    one = tj.wheel_forces(REGOLITH, PAPER_WHEEL, float(load[0]), float(slip[0]), float(beta[0]))
    assert one.drawbar_pull.shape == () and float(one.sinkage) == float(whole.sinkage[0])
    grid = tj.wheel_forces(REGOLITH, PAPER_WHEEL, load[:3, None], slip[:4], 0.1)  # (3, 4)
    assert grid.torque.shape == grid.status.shape == (3, 4)
    assert _wheel_forces.wheel_forces_jit._cache_size() == compiled  # no new compilation
    unpadded = tj.jit(tj.kernels.wheel_forces)(REGOLITH, PAPER_WHEEL, load, slip, beta)
    for k in FORCES + ("sinkage",):
        np.testing.assert_allclose(getattr(whole, k), getattr(unpadded, k), rtol=1e-13)
    np.testing.assert_array_equal(whole.status, unpadded.status)
    # The last state (copied into the padding) is beyond capacity: only it fails.
    capacity = ref.max_load(ref_soil("ishigami2006-regolith"), 0.09, 0.11, 0.2, 0.0)
    over = np.array([40.0, 64.7, 1.5 * capacity])
    out = tj.wheel_forces(REGOLITH, PAPER_WHEEL, over, 0.2, 0.0, throw=False)
    assert np.asarray(out.status).tolist() == [0, 0, tj.RESULTS.load_exceeds_capacity]
    with pytest.raises(RuntimeError, match=r"at index \(2,\); 1 of 3 states failed"):
        tj.wheel_forces(REGOLITH, PAPER_WHEEL, over, 0.2, 0.0)
    # A good last state padding a batch whose first state fails: no failure added.
    out = tj.wheel_forces(REGOLITH, PAPER_WHEEL, over[::-1], 0.2, 0.0, throw=False)
    assert np.asarray(out.status).tolist() == [tj.RESULTS.load_exceeds_capacity, 0, 0]
    # Per-state soil or wheel fields: whichever vary, one compilation.
    by_c = tj.wheel_forces(REGOLITH.replace(c=[800.0, 900.0]), PAPER_WHEEL, 50.0, 0.2, 0.0)
    compiled = _wheel_forces.wheel_forces_jit._cache_size()
    by_b = tj.wheel_forces(REGOLITH, tj.Wheel(0.09, [0.11, 0.2]), 50.0, 0.2, 0.0)
    assert _wheel_forces.wheel_forces_jit._cache_size() == compiled
    alone = tj.wheel_forces(REGOLITH, PAPER_WHEEL, 50.0, 0.2, 0.0)
    for k in FORCES + ("sinkage",):
        np.testing.assert_allclose(getattr(by_c, k)[0], getattr(alone, k), rtol=1e-13)
        np.testing.assert_allclose(getattr(by_b, k)[0], getattr(alone, k), rtol=1e-13)
    # forces_at_sinkage takes the same path.
    h = rng.uniform(0.002, 0.03, n)
    at_h = tj.forces_at_sinkage(REGOLITH, PAPER_WHEEL, h, slip, beta)
    few = tj.forces_at_sinkage(REGOLITH, PAPER_WHEEL, h[:5], slip[:5], beta[:5])
    np.testing.assert_array_equal(few.drawbar_pull, np.asarray(at_h.drawbar_pull)[:5])


# ---------------------------------------------------------------- transformations


def test_jit_vmap_eager_agree():
    loads = jnp.array([20.0, 64.7, 150.0])
    slips = jnp.array([-1.0, 0.2, 0.7])
    betas = jnp.array([0.0, -0.3, 0.5])
    eager = tj.wheel_forces(REGOLITH, PAPER_WHEEL, loads, slips, betas)
    jitted = jax.jit(lambda *a: tj.wheel_forces(REGOLITH, PAPER_WHEEL, *a))(loads, slips, betas)
    vmapped = jax.vmap(lambda *a: tj.wheel_forces(REGOLITH, PAPER_WHEEL, *a))(loads, slips, betas)
    single = [
        tj.wheel_forces(REGOLITH, PAPER_WHEEL, float(l), float(s), float(b))
        for l, s, b in zip(loads, slips, betas)
    ]
    for k in FORCES + ("sinkage",):
        np.testing.assert_allclose(getattr(jitted, k), getattr(eager, k), rtol=1e-13)
        np.testing.assert_allclose(getattr(vmapped, k), getattr(eager, k), rtol=1e-13)
        np.testing.assert_allclose(
            [float(getattr(o, k)) for o in single], getattr(eager, k), rtol=1e-12
        )


def test_tj_jit_compiles_at_top_level_and_stages_inside_traces():
    """`tj.jit`'s compile options apply to a top-level call only (JAX rejects them on a
    staged jit): inside `jit`, `scan`, `vmap` and `grad` it stages as a plain jit."""
    f = tj.jit(lambda x: jnp.sum(jnp.sin(x) * x))
    x = jnp.linspace(0.1, 1.0, 5)
    xs = np.asarray(x)
    expected = float(np.sum(np.sin(xs) * xs))
    assert float(f(x)) == pytest.approx(expected, rel=1e-14)
    assert float(jax.jit(f)(x)) == pytest.approx(expected, rel=1e-14)
    _, scanned = jax.lax.scan(lambda c, k: (c, f(k * x)), 0.0, jnp.ones(2))
    np.testing.assert_allclose(scanned, expected, rtol=1e-14)
    np.testing.assert_allclose(jax.vmap(f)(jnp.stack([x, x])), expected, rtol=1e-14)
    np.testing.assert_allclose(jax.grad(f)(x), np.sin(xs) + xs * np.cos(xs), rtol=1e-14)
    # White box (the wrapper's optioned jit): compiled once, by the top-level call;
    # the traced calls above staged the plain one. A copy keeps working.
    assert f._top._cache_size() == 1
    assert float(copy.deepcopy(f)(x)) == pytest.approx(expected, rel=1e-14)


def test_gradient_with_integer_valued_inputs():
    """Python ints among the state inputs (load, slip, gravity) have no tangent space
    (float0): the implicit derivative must still differentiate the float ones. Checked
    against a central difference of the same function (both compiled: the ints stay
    Python ints inside, closed over)."""

    def pull(c):
        soil = REGOLITH.replace(c=c)
        return tj.kernels.wheel_forces(soil, PAPER_WHEEL, 30, 0, 0.1, 10, tj.DEFAULT_NODES)

    step = 1e-2
    value = jax.jit(lambda c: pull(c).drawbar_pull)
    fd = (value(800.0 + step) - value(800.0 - step)) / (2 * step)
    grad = jax.jit(jax.grad(lambda c: pull(c).drawbar_pull))(800.0)
    np.testing.assert_allclose(grad, fd, rtol=1e-6)


@pytest.mark.slow
def test_second_derivative_through_the_sinkage_root():
    """d^2 F_x / dW^2: a second derivative differentiates the forces' custom_jvp rule,
    which needs the sinkage's own implicit derivative inside it (it was 0 without).
    Forward-over-reverse and reverse-over-reverse against a central difference of the
    gradient (slow: two more compilations of the kernel's derivatives)."""
    grad = jax.grad(lambda w: tj.wheel_forces(REGOLITH, PAPER_WHEEL, w, 0.3, 0.1).drawbar_pull)
    step = 1e-3
    fd = (grad(40.0 + step) - grad(40.0 - step)) / (2 * step)
    assert abs(float(fd)) > 1e-4  # a curvature to find
    np.testing.assert_allclose(jax.grad(grad)(40.0), fd, rtol=1e-6)
    np.testing.assert_allclose(jax.jacfwd(grad)(40.0), fd, rtol=1e-6)


def test_soil_and_wheel_are_pytrees_that_vmap():
    widths = jnp.array([0.08, 0.11, 0.2])
    wheels = tj.Wheel(radius=jnp.full(3, 0.09), width=widths)
    out = jax.vmap(lambda w: tj.wheel_forces(REGOLITH, w, 64.7, 0.3, 0.1).sinkage)(wheels)
    direct = tj.wheel_forces(REGOLITH, tj.Wheel(radius=0.09, width=widths), 64.7, 0.3, 0.1)
    np.testing.assert_allclose(out, direct.sinkage, rtol=1e-13)
    assert np.all(np.diff(np.asarray(out)) < 0)  # wider wheel sinks less
    leaves = jax.tree_util.tree_leaves(REGOLITH)
    assert (
        len(leaves) == 18
    )  # 13 paper fields + n1, skid_transition, lam_s, n1_skid, front_bulldozing


# ---------------------------------------------------------------- status


def test_overload_is_reported_not_hidden():
    capacity = ref.max_load(ref_soil("ishigami2006-regolith"), 0.09, 0.11, 0.2, 0.0)
    out = tj.wheel_forces(
        REGOLITH, PAPER_WHEEL, jnp.array([64.7, 1.5 * capacity]), 0.2, 0.0, throw=False
    )
    assert list(np.asarray(out.status)) == [tj.RESULTS.successful, tj.RESULTS.load_exceeds_capacity]
    with pytest.raises(RuntimeError, match="load_exceeds_capacity"):
        tj.wheel_forces(REGOLITH, PAPER_WHEEL, 1.5 * capacity, 0.2, 0.0)


def test_traced_invalid_input_gives_status_not_silent_nan():
    f = jax.jit(lambda s: tj.wheel_forces(REGOLITH, PAPER_WHEEL, 64.7, s, 0.0))
    out = f(1.5)
    assert int(out.status) == tj.RESULTS.invalid_input
    assert np.isnan(float(out.drawbar_pull))


BAD_SOIL_FIELDS = [
    ("phi", 0.0),
    ("phi", -0.2),
    ("phi", 1.6),
    ("n", 0.0),
    ("c", -500.0),
    ("lam", 1.5),
    ("lam", -0.5),
    ("kx0", 0.0),
    ("rho", -1.0),
    ("a0", 0.9),
    ("kphi", -1e7),
]


def test_traced_out_of_domain_soil_is_invalid_input():
    # Inside jit the Soil constructor cannot check its fields: the kernels do.
    # One batch: row i has BAD_SOIL_FIELDS[i] out of its domain; the last row
    # is the valid preset.
    base = REGOLITH.as_dict()
    rows = [dict(base, **{k: v}) for k, v in BAD_SOIL_FIELDS] + [base]
    fields = {k: jnp.array([r[k] for r in rows]) for k in base}

    @jax.jit
    def run(fields):
        soil = REGOLITH.replace(**fields)
        return (
            tj.wheel_forces(soil, PAPER_WHEEL, 64.7, 0.3, 0.1),
            tj.forces_at_sinkage(soil, PAPER_WHEEL, 0.01, 0.3, 0.1),
        )

    for out in run(fields):
        status = np.asarray(out.status)
        assert list(status[:-1]) == [tj.RESULTS.invalid_input] * len(BAD_SOIL_FIELDS), status
        assert np.all(np.isnan(np.asarray(out.drawbar_pull)[:-1]))
        assert status[-1] == tj.RESULTS.successful and np.isfinite(out.drawbar_pull[-1])


def test_friendly_inputs_lists_empty_and_named_shape_errors():
    # Issue 14: lists are arrays, empty batches are empty results, shape
    # mismatches and a too-deep sinkage name the offending argument and value.
    lists = tj.wheel_forces(REGOLITH, PAPER_WHEEL, [40.0, 64.7], [0.1, 0.3], (0.0, 0.2))
    arrays = tj.wheel_forces(
        REGOLITH, PAPER_WHEEL, np.array([40.0, 64.7]), np.array([0.1, 0.3]), np.array([0.0, 0.2])
    )
    np.testing.assert_array_equal(lists.drawbar_pull, arrays.drawbar_pull)
    empty = tj.wheel_forces(REGOLITH, PAPER_WHEEL, np.zeros((0, 3)) + 40.0, 0.2, 0.1)
    assert empty.drawbar_pull.shape == (0, 3) and empty.status.shape == (0, 3)
    assert tj.forces_at_sinkage(REGOLITH, PAPER_WHEEL, [], 0.2, 0.1).sinkage.shape == (0,)
    with pytest.raises(ValueError, match=r"load \(3,\), slip \(4,\)"):
        tj.wheel_forces(REGOLITH, PAPER_WHEEL, np.full(3, 40.0), np.zeros(4), 0.1)
    with pytest.raises(ValueError, match=r"got 0.2 at index \(1,\)"):
        tj.forces_at_sinkage(REGOLITH, PAPER_WHEEL, [0.01, 0.2, 0.03], 0.1, 0.1)


def test_coarse_normal_force_and_one_fine_step():
    """The sinkage solve's coarse F_z (two panels of 8 nodes, its first phase)
    against the reference on the benchmark's kind of states (paper wheel and
    soil, loads 10-80 N, s in [-0.9, 0.9], |beta| <= 30 deg) at their solved
    sinkage: within 2e-6 relative (measured: at most 8.3e-7 on 4096 such
    states). There the fine phase needs one evaluation (nearly always), its
    first step trusted on the coarse phase's slope. The coarse rule integrates F_z only."""
    rng = np.random.default_rng(3)
    n = 24
    load, slip = rng.uniform(10, 80, n), rng.uniform(-0.9, 0.9, n)
    beta = np.radians(rng.uniform(-30, 30, n))
    out = tj.wheel_forces(REGOLITH, PAPER_WHEEL, load, slip, beta)
    # One fine evaluation for nearly all (0.2-0.4 % of 2048 random regolith
    # states with s in [-1, 1] took two), never more than two here.
    steps = np.asarray(out.num_steps)
    assert steps.max() <= 2 and np.mean(steps == 1) >= 0.9
    coarse = tj.kernels.contact_integrals(
        REGOLITH, PAPER_WHEEL, out.sinkage, slip, beta, tj.EARTH, normal_only=True, coarse=True
    )["normal_force"]
    soil = ref_soil("ishigami2006-regolith")
    theirs = [
        ref.normal_force(soil, 0.09, 0.11, h, s, b) for h, s, b in zip(out.sinkage, slip, beta)
    ]
    np.testing.assert_allclose(coarse, theirs, rtol=2e-6)


def test_forces_moved_to_the_root_match_the_fine_forces_there():
    """Batches of more than a block (`chunk` states) move the fine forces to the root
    along their ratio slopes instead of evaluating them there (terrajax._moved_root);
    smaller ones, and derivatives, keep the fine solve. On 1500 states in one call
    that mix the benchmark's regolith states with braking to the locked wheel, wide
    slip angles and snow, so that some take further passes (num_steps > 1): within
    1e-8 of the load (the move is trusted to ~3e-9) of the fine quadrature's own
    forces at the returned sinkage (`forces_at_sinkage`) and of the fine solve (the
    same states in blocks of 1500, one block). The status is the same in both."""
    rng = np.random.default_rng(8)
    n = 1500
    snow = rng.uniform(size=n) < 0.3
    load = np.where(snow, rng.uniform(2, 40, n), rng.uniform(10, 80, n))
    slip, beta = rng.uniform(-1, 1, n), np.radians(rng.uniform(-60, 60, n))
    slip[:6] = [-1.0, -0.9999, -0.999, 0.0, 1.0, -0.5]
    soil = tj.soils.get("wong-snow-us")
    soils = jax.tree_util.tree_map(lambda a, b: np.where(snow, a, b), soil, REGOLITH)
    kernel = tj.jit(tj.kernels.wheel_forces, static_argnames=("chunk",))
    moved = kernel(soils, PAPER_WHEEL, load, slip, beta, tj.EARTH)
    fine = kernel(soils, PAPER_WHEEL, load, slip, beta, tj.EARTH, chunk=n)
    np.testing.assert_array_equal(moved.status, fine.status)
    ok = np.asarray(moved.status) == tj.RESULTS.successful
    assert ok.mean() > 0.8 and np.asarray(moved.num_steps)[ok].max() >= 2
    at = tj.forces_at_sinkage(soils, PAPER_WHEEL, np.where(ok, moved.sinkage, 0.01), slip, beta)
    for k in FORCES:
        scale = PAPER_WHEEL.radius if k == "torque" else 1.0
        for other in (at, fine):
            gap = np.abs(np.asarray(getattr(moved, k)) - np.asarray(getattr(other, k)))[ok]
            assert np.max(gap / scale / load[ok]) <= 1e-8, k
    np.testing.assert_allclose(moved.sinkage, fine.sinkage, rtol=1e-8)


def test_materialized_values_are_their_inputs():
    """The one-trip loop that materialises the rear cuts returns its inputs, also
    where the first element (its trip counter's seed) is NaN or infinite."""
    from terrajax._materialize import materialized

    for first in (np.nan, np.inf, -2.5):
        x, y = jnp.array([first, 1.0, np.inf]), jnp.arange(3.0)
        a, b = jax.jit(materialized)(x, y)
        np.testing.assert_array_equal(a, x)
        np.testing.assert_array_equal(b, y)
    # An empty batch has no seed element (review, session 21: an IndexError).
    a, b = jax.jit(materialized)(jnp.zeros((0,)), jnp.zeros((0, 2)))
    assert a.shape == (0,) and b.shape == (0, 2)


def test_a_traced_empty_batch_has_empty_forces():
    """The kernels under a caller's jit accept a batch of no states."""
    kernel = jax.jit(
        lambda h: tj.kernels.forces_at_sinkage(REGOLITH, PAPER_WHEEL, h, h - 0.5, 0.1).normal_force
    )
    assert kernel(jnp.zeros((0,))).shape == (0,)


def test_float32_skid_reversal_derivative_is_finite_at_a_tiny_slip():
    """With a skid reversal, c_t = skid_transition s^2 (theta_f - theta_m) ~ 1e-20 at
    s = -1e-9: the zone's slope chord_t / c_t took an infinite derivative in float32
    (c_t^2 underflows; review, session 21). Its series there gives the derivative,
    close to float64's."""
    soil = REGOLITH.replace(skid_transition=0.3)

    def drawbar(s, dtype):
        cast = lambda t: jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), t)  # noqa: E731
        return tj.kernels.forces_at_sinkage(
            cast(soil), cast(PAPER_WHEEL), dtype(0.01), s, dtype(0.2)
        ).drawbar_pull

    for s in (-1e-9, -1e-5, -2e-3):
        d32 = jax.grad(drawbar)(np.float32(s), np.float32)
        d64 = jax.grad(drawbar)(np.float64(s), np.float64)
        assert np.isfinite(d32) and np.isfinite(d64), (s, d32, d64)
        np.testing.assert_allclose(d32, d64, rtol=1e-3, err_msg=str(s))
