defaults:
  - model_schema
  - _self_
# null: the bundled small model (model/weights/small-synthetic.pt), or a random small model
checkpoint: null
