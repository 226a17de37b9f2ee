#pragma once
/// @file bfa.hpp
/// Umbrella header: includes the public headers, nothing else. The hot path needs only
/// pruner.hpp (or selection.hpp for selection from scores alone).

#include "bfa/adam.hpp"
#include "bfa/annotate.hpp"
#include "bfa/aux_loss.hpp"
#include "bfa/error.hpp"
#include "bfa/fit.hpp"
#include "bfa/heads.hpp"
#include "bfa/io/safetensors.hpp"
#include "bfa/io/tokens.hpp"
#include "bfa/io/weights.hpp"
#include "bfa/layout.hpp"
#include "bfa/limits.hpp"
#include "bfa/mlp.hpp"
#include "bfa/mlp_backward.hpp"
#include "bfa/precision.hpp"
#include "bfa/pruner.hpp"
#include "bfa/quality.hpp"
#include "bfa/selection.hpp"
#include "bfa/spatial_weighting.hpp"
#include "bfa/strategies.hpp"
#include "bfa/synthetic.hpp"
#include "bfa/tensor.hpp"
#include "bfa/train.hpp"
#include "bfa/version.hpp"
#include "bfa/viz.hpp"
