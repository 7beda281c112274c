# Model mismatch: the plant's link masses and inertias differ from the nominal model (Gaz et al. 2019)
# the controllers use, each link's factor drawn uniformly within ±20 % from the run's seed.
# Source: the AIC/MRAC reference code carries a commented-out ±20 % link-mass test (docs/reference.md, AIC);
# inertias get the same range (ASSUMPTION: the identified inertias are less certain than the masses).
# CoM, friction and damping stay nominal here. The drawn factors are in the bag's metadata.
description: link masses and inertias drawn within ±20 % of the nominal model
mismatch:
  mass_range: 0.20                # ±20 % per link 1..7, uniform
  inertia_range: 0.20             # ±20 % per link 1..7, uniform (whole tensor scaled: stays valid)
