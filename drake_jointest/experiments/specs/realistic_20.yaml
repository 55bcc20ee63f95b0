# 20 robots drawn from the realistic scenario's error distributions (stiffness, damping,
# friction, reducer play, payload, accelerometer mount, delay, ...; docs/error_models_*.md),
# each running the square path of Chen & Tomizuka (2014) §V-B with every Table I method.
#   drake-jointest sweep --spec realistic_20 --out DIR
# Results for this spec: docs/sweep.md.
scenario: realistic
robots: 20
seed: 0
methods: [Motor, KKF-Offline, KKF-Online, InvKine, KKF-Offline-Unc, KKF-Online-Unc,
  InvKine-Unc]
grid: {}
