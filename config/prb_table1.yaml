# PRB parameter set of the paper's Table 1 (fit to FEA), with the FEA rod of Sec. 3.2 (SI units).
# ROS 2 params-file form: applies to any node that loads it; `prb solve --params` reads it too.
/**:
  ros__parameters:
    prb_set: ''                # use the values below (estimator_node)
    prb:
      gamma1: 0.1699
      k_eta2: 2.5064
      k_eta3: 4.8339
      k_theta2: 2.4914
      k_theta3: 5.0303
    length: 0.05               # m
    youngs_modulus: 350.0e+6   # Pa
    second_moment: 4.91e-14    # m^4 (4.91e-2 mm^4, a 1 mm solid rod)
