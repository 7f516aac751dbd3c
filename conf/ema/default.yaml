defaults:
  - ema_schema
  - _self_
momentum: 0.99
final_momentum: 0.99
