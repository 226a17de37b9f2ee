#pragma once
/// @file train.hpp
/// Training support for the two importance heads (docs/training.md), one concept per
/// header, all included here:
///
/// - mlp_backward.hpp: the backward pass of an Mlp and of both heads (tapes, gradients);
/// - aux_loss.hpp:     the BCE auxiliary losses of BFA++ post-training and all their
///                     gradients (heads, token rows, summary vectors);
/// - adam.hpp:         Adam / AdamW;
/// - fit.hpp:          data sets of frozen features, held-out evaluation, and `fit`.

#include "bfa/adam.hpp"
#include "bfa/aux_loss.hpp"
#include "bfa/fit.hpp"
#include "bfa/mlp_backward.hpp"
