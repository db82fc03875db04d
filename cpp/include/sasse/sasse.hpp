#pragma once
// Umbrella header of the sasse C++ library.
#include "sasse/absolute_pose.hpp"
#include "sasse/codec.hpp"
#include "sasse/decode.hpp"
#include "sasse/encoding.hpp"
#include "sasse/format.hpp"
#include "sasse/landmarks.hpp"
#include "sasse/model.hpp"
#include "sasse/pgo.hpp"
#include "sasse/local_features.hpp"
#include "sasse/sections.hpp"
#include "sasse/version.hpp"
#include "sasse/vlad.hpp"
