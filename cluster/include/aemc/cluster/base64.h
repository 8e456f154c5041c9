// Standard base64 (RFC 4648, padded), the encoding of keys and values in etcd's JSON gateway.
#pragma once

#include <optional>
#include <string>
#include <string_view>

namespace aemc::cluster {

/// `bytes` in padded standard base64 (OpenSSL's EVP_EncodeBlock).
std::string Base64Encode(std::string_view bytes);
/// The bytes of padded standard base64 `text`; nullopt if `text` is not valid base64 (length
/// not a multiple of 4, a character outside the alphabet, misplaced padding).
std::optional<std::string> Base64Decode(std::string_view text);

}  // namespace aemc::cluster
