defaults:
  - loss_schema
  - _self_
coord_ce: 1.0
huber: 0.1
huber_delta: 1.0
visibility: 1.0
per_layer: true
layer_reduction: sum
real_weight: 1.0
syn_weight: 1.0
