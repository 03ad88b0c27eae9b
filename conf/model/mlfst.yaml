# This project's MLF-ST (the default): a shared trunk over the whole flattened window, into a
# direct trajectory head (every future step from the whole window; any WS and HS) and a state
# head. model=paper is the paper's stacked-LSTM network, kept exact.
arch: window
hidden: 512        # width of each trunk layer
layers: 2          # trunk layers (Linear -> ReLU)
head_hidden: 256   # trajectory head's hidden layer
state_hidden: 64   # state head's hidden layer
dropout: 0.0
