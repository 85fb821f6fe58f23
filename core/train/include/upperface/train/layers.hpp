// The trainable layers (upperface/nn/layers.hpp) under the names the trainers call them by.
#pragma once
#include "upperface/model/batch.hpp"
#include "upperface/nn/layers.hpp"

namespace upperface::train {

using nn::dropout_backward;
using nn::dropout_forward;
using nn::expand_words_backward;
using nn::expand_words_forward;
using nn::leaky_relu_backward;
using nn::leaky_relu_forward;
using nn::lstm_backward;
using nn::lstm_forward;
using nn::LstmDims;
using nn::softmax_cross_entropy_backward;
using nn::softmax_cross_entropy_forward;
using upperface::word_of_frames;

}  // namespace upperface::train
