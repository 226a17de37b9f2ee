#pragma once
/// @file bfa.hpp
/// Umbrella header: includes the public headers, nothing else.

#include "bfa/error.hpp"
#include "bfa/heads.hpp"
#include "bfa/layout.hpp"
#include "bfa/mlp.hpp"
#include "bfa/pruner.hpp"
#include "bfa/selection.hpp"
#include "bfa/spatial_weighting.hpp"
#include "bfa/tensor.hpp"
#include "bfa/version.hpp"
