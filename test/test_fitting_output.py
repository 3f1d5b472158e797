"""
The params YAML of `prb fit` loads into estimator_node (its own process, real DDS on loopback).

The node's parameters afterwards hold the fitted five values and `prb_set` is '' so they are used.
"""
import numpy as np
import pytest
from rcl_interfaces.srv import GetParameters

from graph import spin_until
from prb_estimator.ros.bringup import Bringup, call_service
from prb_estimator.core.model.solvers import solve_tip_loads
from prb_estimator.core.fitting import fit, fit_params_yaml
from prb_estimator.core.model.params import PAPER_FEA_ROD, PRBParams
from prb_estimator.core.parameters.estimator_node import load_params_file
from prb_estimator.core.rod.datasets import random_loads

pytestmark = pytest.mark.graph


def test_estimator_node_loads_fitted_params(ros_domain_id, rclpy_node, tmp_path):
    loads = random_loads(40, seed=2)
    truth = PRBParams.symmetric(0.1312345678, 2.2, 4.1, 2.6, 10.0)
    tips = solve_tip_loads(truth, PAPER_FEA_ROD, loads[:, :3], loads[:, 3:]).kin.tip
    res = fit(loads, tips, PAPER_FEA_ROD, 'symmetric', progress=False)
    path = tmp_path / 'fitted.yaml'
    path.write_text(fit_params_yaml(res.params, PAPER_FEA_ROD, ['test']))
    params, rod = load_params_file(path)
    np.testing.assert_allclose(params.symmetric_vector(), res.p, rtol=1e-15)
    with Bringup(ros_domain_id, tmp_path / 'logs') as b:
        b.start(
            'estimator_node',
            'prb_estimator.ros.nodes.estimator_node',
            namespace='fit_test',
            params_file=path,
            params={'contact_arc_lengths': [0.02, 0.04]},
        )  # inside this 50 mm rod
        cli = rclpy_node.create_client(GetParameters, '/fit_test/estimator_node/get_parameters')
        assert spin_until(rclpy_node, cli.service_is_ready, 20), b.log_text(
            'fit_test/estimator_node'
        )
        names = [
            'prb_set',
            'prb.gamma1',
            'prb.k_eta2',
            'prb.k_eta3',
            'prb.k_theta2',
            'prb.k_theta3',
            'length',
            'youngs_modulus',
            'second_moment',
        ]
        # sent again should an answer be lost
        vals = call_service(cli, GetParameters.Request(names=names), 10.0,
                            wait=lambda f, s: spin_until(rclpy_node, f.done, s)).values
        assert vals[0].string_value == ''
        got = [v.double_value for v in vals[1:6]]
        np.testing.assert_allclose(got, res.p, rtol=1e-15)
        assert [v.double_value for v in vals[6:]] == [
            rod.length,
            rod.youngs_modulus,
            rod.second_moment,
        ]
        assert not b.dead(), b.log_text('fit_test/estimator_node')
