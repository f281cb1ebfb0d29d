"""Pure math of the consensus actor-critic formation controller: graphs, weights, errors, training, LQR, eq. 22."""
