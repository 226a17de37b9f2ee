// Explicit instantiations of the training templates for float and double, so that the
// callers' translation units (the CLI, the tests) do not compile them again.
#include "bfa/train.hpp"

namespace bfa {

template class Adam<float>;
template class Adam<double>;

template AuxLoss aux_loss<float>(const Heads<float>&, const ViewLayout&, const ConstRowRef<float>&,
                                 const ConstRowRef<float>&, const Eigen::Ref<const VectorX<float>>&,
                                 const Eigen::Ref<const VectorX<float>>&, const AuxLossWeights&,
                                 AuxGradients<float>*);
template AuxLoss aux_loss<double>(const Heads<double>&, const ViewLayout&,
                                  const ConstRowRef<double>&, const ConstRowRef<double>&,
                                  const Eigen::Ref<const VectorX<double>>&,
                                  const Eigen::Ref<const VectorX<double>>&, const AuxLossWeights&,
                                  AuxGradients<double>*);

template EvalMetrics evaluate<float>(const Heads<float>&, const Dataset<float>&,
                                     const AuxLossWeights&);
template EvalMetrics evaluate<double>(const Heads<double>&, const Dataset<double>&,
                                      const AuxLossWeights&);

template std::vector<EpochReport> fit<float>(Heads<float>&, const Dataset<float>&,
                                             const TrainOptions&, const Dataset<float>*,
                                             const EpochCallback&);
template std::vector<EpochReport> fit<double>(Heads<double>&, const Dataset<double>&,
                                              const TrainOptions&, const Dataset<double>*,
                                              const EpochCallback&);

}  // namespace bfa
