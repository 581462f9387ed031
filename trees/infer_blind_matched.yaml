# InFeR with its sides picked blind: the informed tree `infer` whole (the guard, the memory, the route reading,
# Wait and Creep), but each detection's left and right are swapped or not by a seeded coin (`random_sides`), so
# the side a recovery steps to ignores where the heatmap puts the trouble. Everything else is decided as in
# `infer`: whether the trouble is localised, ahead, beside or everywhere, what was tried here, where the route
# bends. Beside `infer`, it measures what the heatmap's side is worth (the paper's H2); `infer_blind` is the
# paper's own blind tree (a random macro-action, no guard, no memory).
name: infer_blind_matched
description: the informed tree with its sides picked at random (the heatmap's side ablated alone)
based_on: infer
parameters:
  - random_sides: true
