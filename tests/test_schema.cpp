// The generated FlatBuffers code: a pose survives the wire exactly, and the Verifier refuses
// buffers that are truncated or corrupted before anything reads them.
#include <vector>

#include <gtest/gtest.h>

#include "vw/schema/vw_generated.h"

TEST(Schema, PoseSampleRoundTripAndVerification) {
  flatbuffers::FlatBufferBuilder fbb;
  const vw::proto::Pose pose(vw::proto::Quat(0.5f, -0.5f, 0.5f, 0.5f),
                             vw::proto::Vec3(1.25f, -2.0f, 3.5f));
  fbb.Finish(vw::proto::CreatePoseSample(fbb, 0x0000000100000007ull, 42, &pose));
  const std::vector<uint8_t> bytes(fbb.GetBufferPointer(), fbb.GetBufferPointer() + fbb.GetSize());

  flatbuffers::Verifier ok(bytes.data(), bytes.size());
  ASSERT_TRUE(ok.VerifyBuffer<vw::proto::PoseSample>(nullptr));
  const auto* s = flatbuffers::GetRoot<vw::proto::PoseSample>(bytes.data());
  EXPECT_EQ(s->model_id(), 0x0000000100000007ull);
  EXPECT_EQ(s->tick(), 42u);
  EXPECT_EQ(s->pose()->q().a(), 0.5f);
  EXPECT_EQ(s->pose()->q().b(), -0.5f);
  EXPECT_EQ(s->pose()->p().z(), 3.5f);

  for (std::size_t cut = 0; cut < bytes.size(); ++cut) {
    flatbuffers::Verifier truncated(bytes.data(), cut);
    EXPECT_FALSE(truncated.VerifyBuffer<vw::proto::PoseSample>(nullptr)) << "cut at " << cut;
  }
  std::vector<uint8_t> bad = bytes;
  bad[0] = 0xff;  // root offset far past the end
  bad[1] = 0xff;
  flatbuffers::Verifier corrupt(bad.data(), bad.size());
  EXPECT_FALSE(corrupt.VerifyBuffer<vw::proto::PoseSample>(nullptr));
}
