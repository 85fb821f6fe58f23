# upperface_train: corpora (build, demo), the optimiser, the trainer and the trainable models (the
# transformer; the LSTM baseline's initialisation and backward).
upperface_core_library(train)
target_link_libraries(upperface_train PUBLIC upperface_model upperface_prosody)
