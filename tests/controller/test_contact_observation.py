"""What the agents observe of the contact (eq. 25): rim friction is no contact of the x-y axes."""

import numpy as np

from services.controller.contact import observed_f_env, tangential_friction
from services.controller.tasks import ContactForceTask

MU, CONTACT = 0.5, 2.0


def test_friction_inside_the_cone_reads_zero_on_that_axis_only():
    f = np.array([-8.0, 3.0, -20.0, 0.4, -0.2, 0.0])      # pressing 20 N, 8 N and 3 N of rim friction
    seen = observed_f_env(f, MU, CONTACT)
    assert tangential_friction(f, MU, CONTACT) == (0, 1)
    np.testing.assert_array_equal(seen, [0.0, 0.0, -20.0, 0.4, -0.2, 0.0])
    np.testing.assert_array_equal(f, [-8.0, 3.0, -20.0, 0.4, -0.2, 0.0])  # the input is left alone


def test_a_wall_beyond_the_cone_or_without_pressing_stays_a_contact():
    wall = np.array([15.0, 0.0, -20.0, 0, 0, 0])          # 15 N > mu 20 N: a side wall, not friction
    assert tangential_friction(wall, MU, CONTACT) == ()
    np.testing.assert_array_equal(observed_f_env(wall, MU, CONTACT), wall)
    free_z = np.array([6.0, -6.0, -1.0, 0, 0, 0])         # no pressing along z: nothing is friction
    np.testing.assert_array_equal(observed_f_env(free_z, MU, CONTACT), free_z)


def test_fc_presses_no_tangential_axis_where_the_agents_see_friction():
    fc = ContactForceTask(CONTACT, [0, 0, 1, 0, 0, 0], mu=MU)
    f = np.array([-8.0, 12.0, -20.0, 0, 0, 0])            # x: friction; y: 12 N > 10 N, a wall
    f_ctc = fc.update_local(f, np.full(6, 5.0), np.zeros(6))
    assert f_ctc[0] == 0.0 and f_ctc[1] == -5.0 and f_ctc[2] == 5.0
    assert observed_f_env(f, MU, CONTACT)[0] == 0.0 and observed_f_env(f, MU, CONTACT)[1] == 12.0


def test_a_forward_pull_along_the_tool_axis_is_no_contact_of_that_axis():
    sign = [0, 0, 1, 0, 0, 0]
    pulled = np.array([1.0, -0.5, 24.0, 0.3, 0.1, 0.0])   # the bore's friction on a peg pulled out
    np.testing.assert_array_equal(observed_f_env(pulled, MU, CONTACT, sign), [1.0, -0.5, 0.0, 0.3, 0.1, 0.0])
    pressing = np.array([0.0, 0.0, -20.0, 0, 0, 0])        # the surface pushes back: a contact
    np.testing.assert_array_equal(observed_f_env(pressing, MU, CONTACT, sign), pressing)
    np.testing.assert_array_equal(observed_f_env(pulled, MU, CONTACT), pulled)  # no sign: as sensed


def test_fc_holds_zero_force_off_the_tool_axis_unless_it_presses_walls():
    f = np.array([15.0, -12.0, -20.0, 2.0, -1.0, 0.0])     # bore walls and a tilt moment
    compliant = ContactForceTask(CONTACT, [0, 0, 1, 0, 0, 0], mu=MU, press_walls=False)
    f_ctc = compliant.update_local(f, np.full(6, 5.0), np.zeros(6))
    np.testing.assert_array_equal(f_ctc, [0.0, 0.0, 5.0, 0.0, 0.0, 0.0])
    pressing = ContactForceTask(CONTACT, [0, 0, 1, 0, 0, 0], mu=MU, press_walls=True)
    np.testing.assert_array_equal(pressing.update_local(f, np.full(6, 5.0), np.zeros(6)), [-5, 5, 5, 0, 0, 0])
