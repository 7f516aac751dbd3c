defaults:
  - model_schema
  - _self_
# null: the bundled default (model.weights.DEFAULT: model/weights/ego-small*.pt), or a random small model
checkpoint: null
