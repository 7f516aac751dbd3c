# No augmentation: the student sees the teacher's view, a plain full-frame resize.
defaults:
  - augment_schema
  - _self_
enabled: false
out_size: [256, 256]
