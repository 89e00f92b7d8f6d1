"""The bore of the peg-in-hole scene: 0.25 mm radial clearance, the peg goes in only when aligned."""

import numpy as np
import pybullet as p
from sim_helpers import drive_down


def _min_contact_distance(world):
    cps = p.getContactPoints(bodyA=world.robot, physicsClientId=world.cid)
    return min((c[8] for c in cps), default=0.0)


def test_aligned_peg_enters_the_bore(make_world):
    world = make_world()
    world.reset("peg_in_hole", seed=0, hole_offset=(0.0, 0.0))  # the nominal, untilted bore
    mouth, _ = world.hole_pose()
    drive_down(world, mouth[:2], depth_below_mouth=0.035)
    truth = world.truth()
    assert truth["insertion_depth_m"] > 0.025 and truth["inserted"]
    assert truth["translation_misalignment_mm"] < 0.25 + 0.05      # the clearance
    assert _min_contact_distance(world) > -5e-4                      # no penetration of the walls
    # the bottom pushes the peg back: the F/T sees it along its axis
    assert world.ft_wrench()[2] < -1.0


def test_peg_3mm_off_is_blocked_by_the_block(make_world):
    world = make_world()
    world.reset("peg_in_hole", seed=0, hole_offset=(0.0, 0.0))  # the nominal, untilted bore
    mouth, _ = world.hole_pose()
    drive_down(world, mouth[:2] + [0.003, 0.0], depth_below_mouth=0.035)
    truth = world.truth()
    assert truth["in_contact"] and not truth["inserted"]
    assert abs(truth["insertion_depth_m"]) < 5e-4
    assert 1.5 < truth["translation_misalignment_mm"] < 3.5      # the compliant peg leans towards the bore
    assert truth["contact_force_n"] > 20.0                       # the impedance pushes 35 mm deep: ~70 N
    assert _min_contact_distance(world) > -5e-4


def test_offset_hole_is_found_at_its_pose(make_world):
    world = make_world()
    world.reset("peg_in_hole", seed=0, hole_offset=(0.01, -0.008, 0.0))
    mouth, _ = world.hole_pose()
    drive_down(world, mouth[:2], depth_below_mouth=-0.02, steps=1200, ramp=800)   # above the mouth first
    drive_down(world, mouth[:2], depth_below_mouth=0.035, steps=1500, ramp=800)
    assert world.truth()["insertion_depth_m"] > 0.025
    np.testing.assert_allclose(world.truth()["hole_mouth"], mouth)
