defaults:
  - eval_schema
  - _self_
every: 0
labeled: generator
num_videos: 4
clip_len: 24  # frames per evaluation clip, whatever data.clip_len is (comparable across runs)
