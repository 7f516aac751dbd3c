defaults:
  - pseudo_label_schema
  - _self_
query_sampling: uniform
p_first: 0.8
use_certainty: true
cycle_filter: true
cycle_threshold: 4.0
