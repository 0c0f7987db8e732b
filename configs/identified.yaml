# The model rt-ctrl identify fitted to the scorecard's hidden arm (rt-ctrl compare, condition identified).
# The arm: Table 4.1 per direction, dry friction 1.1 times, J = 0.030 kg m^2, 0.5 counts of noise;
# made with: rt-ctrl identify --set plant.friction_set=asymmetric --set plant.friction_scale=1.1
#   --set model.inertia_kgm2=0.03 --set plant.noise_counts=0.5 --set plant.seed=21 --out DIR
# (DIR/model.yaml below; the true Fs are 0.63085 / 0.56353 Nm, the fit is 0.13 / 0.17 % high).
# identified by rt-ctrl identify 0.1.0 from: breakaway, inertia, velocity
# kept from the config (not measured): positive.beta, negative.beta
model:
  inertia_kgm2: 0.0300025
  positive:
    fs_nm: 0.631704
    fc_nm: 0.43906
    vs_rad_s: 0.0683036
    beta: 1.0
    b_nms_rad: 0.0826682
  negative:
    fs_nm: 0.564476
    fc_nm: 0.427666
    vs_rad_s: 0.0807773
    beta: 1.0
    b_nms_rad: 0.0790151
