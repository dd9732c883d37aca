"""The learned body prior: a network trained on simulated recordings of
mocap that predicts the joint rotations from what the device measures over
the last second, with an uncertainty per rotation (:mod:`.features`: its
inputs, :mod:`.network`: the model and its inference, :mod:`.training`:
the data and the training that make the shipped weights, :mod:`.predict`:
the prediction on a problem, offline and frame by frame)."""
