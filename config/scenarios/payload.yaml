# A realistic object of about 1 kg held at the flange, unknown to the controllers' model.
# Source: ASSUMPTION, a 1 kg, 10 cm solid cube whose centre sits 10 cm beyond the flange
# (a typical pick-and-place part in a gripper; the Panda's rated payload is 3 kg, datasheet).
# Inertia of a solid cube about its centre: m a² / 6 = 1.0 · 0.1² / 6 = 1.667e-3 kg·m².
# Set known: true to give the controllers' model the payload too (model-based laws then compensate it).
description: 1 kg payload 10 cm beyond the flange, unknown to the controllers
payload:
  mass: 1.0                       # kg
  com: [0.0, 0.0, 0.1]            # m, flange frame (panda_link8), along the flange's z axis
  inertia: {ixx: 1.667e-3, iyy: 1.667e-3, izz: 1.667e-3, ixy: 0.0, ixz: 0.0, iyz: 0.0}  # kg·m² about the CoM
  known: false
