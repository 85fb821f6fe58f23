# upperface_model: the transformer (config, forward, decoding) and the LSTM baseline for inference,
# the model input batch, utterance decoding, predict_curves and the Predictor.
upperface_core_library(model)
target_link_libraries(upperface_model PUBLIC upperface_nn upperface_text upperface_speech upperface_formats)
