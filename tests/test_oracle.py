"""The oracle's ranking quantity: the true translation and rotation error of each predicted pair.

(That AIS scores, unlike the oracle, do not read the pool's pose files is tested with the
poseless pools, tests/test_poseless.py.)
"""

import numpy as np


def test_oracle_error_is_the_true_translation_error():
    from activelo_dist.core.se3 import euler_to_rotation, make_se3
    from activelo_dist.model.oracle import pair_errors

    T_gt = np.stack([make_se3(euler_to_rotation(np.array([0.0, 0.0, 0.1])), np.array([1.0, 0.0, 0.0]))] * 2)
    T_pred = T_gt.copy()
    T_pred[1] = T_gt[1] @ make_se3(euler_to_rotation(np.array([0.0, 0.0, np.radians(2.0)])), np.array([0.0, 0.3, 0.0]))
    t, r = pair_errors(T_pred, T_gt)
    np.testing.assert_allclose(t, [0.0, 0.3], atol=1e-12)
    np.testing.assert_allclose(r, [0.0, 2.0], atol=1e-9)
