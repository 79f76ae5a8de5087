# The network layer: Boost.Asio/Beast server and client, and the /api/v1 protocol. Never
# includes Qt or VTK.
piazza_add_library(piazza_net
  SOURCES
    api.cc
    client.cc
    demo.cc
    http_message.cc
    model_wire.cc
    phone_client.cc
    request_parsing.cc
    server.cc
    tls.cc
    web_pages.cc
  PUBLIC
    piazza_hub
    nlohmann_json::nlohmann_json
  PRIVATE
    piazza_capture
    piazza_image
    Boost::headers
    OpenSSL::SSL
    OpenSSL::Crypto
    Threads::Threads
)
