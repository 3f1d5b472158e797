# PRB parameter set of the paper's Table 3 (fit to experiment), with the experimental catheter of
# Sec. 4.1: PEBAX tube, OD 2 mm, ID 1.2 mm (I = pi/64 (OD^4 - ID^4)), single segment 52 mm.
# E of PEBAX is not given in the paper; 300 MPa is a typical value for 63D grades (our choice).
/**:
  ros__parameters:
    prb_set: ''                # use the values below (estimator_node)
    prb:
      gamma1: 0.1184
      k_eta2: 1.8895
      k_eta3: 5.6053
      k_theta2: 2.0106
      k_theta3: 5.0667
    length: 0.052              # m
    youngs_modulus: 300.0e+6   # Pa
    second_moment: 6.836e-13   # m^4
