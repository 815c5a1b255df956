// Protocol 1.0 messages of the engine-free runtime: every message read back as written, what the
// parsers accept and refuse, and the client-side checks before a message goes out. NUnit, as
// Unity's Test Runner runs it (Window → General → Test Runner → EditMode).
using System;
using System.Collections.Generic;
using NUnit.Framework;

namespace Pihr.Tests
{
    [TestFixture]
    public class MessageTests
    {
        /// <summary>One sample of every message of protocol 1.0, both directions: the package's one
        /// list of them (tests/clients/test_unity_client.py prints it and reads every frame with
        /// the server's own models).</summary>
        public static List<Message> Samples()
        {
            var scene = Json.ParseObject("{\"name\": \"t\", \"table\": {\"size\": [2.0, 1.0]}, \"users\": " +
                                         "[{\"id\": \"u1\", \"reset_point\": [1.9, 0.1], \"rest_point\": [1.0, 0.1]}]}");
            var state = new StateMessage();
            state.Props["R1"] = new Vec3(0.5, 0.25, 0.0);
            state.Objects["V1"] = new Vec3(0.75, 0.3, 0.0);
            state.Users["u1"] = new UserStatus { Phase = "reaching", Connected = true, HandReal = new Vec3(1, 0.1, 0),
                                                 HandVirtual = new Vec3(1.05, 0.1, 0),
                                                 // the counters the server sends too (kept as they came, in Raw)
                                                 Raw = Json.ParseObject("{\"moves\": 2, \"resets\": 1, \"redirections\": 3}") };
            return new List<Message>
            {
                new HelloMessage { User = "u1", Token = "t0k3n" },
                new HelloMessage { User = "u1", Token = "t0k3n", Session = "default" },
                new PoseMessage { Seq = 7, T = 1.25, Hand = new Vec3(0.1, 0.2, 0.3) },
                new PoseMessage { Seq = 8, T = 0.0, Hand = new Vec3(0.1, 1e-17, 0.0),
                                  Props = new Dictionary<string, Vec3> { { "R1", new Vec3(0.5, 0.25, 0.0) } } },
                new PickMessage { Object = "V1" },
                new PlaceMessage { Target = new Vec3(1.2, 0.8, 0.0) },
                new GrabbedMessage(),
                new PlacedMessage(),
                new PlacedMessage { Position = new Vec3(1.0, 0.5, 0.0) },
                new ResetDoneMessage(),
                new ByeMessage(),
                new WelcomeMessage { Protocol = "1.0", User = "u1", Scene = scene,
                                     Thresholds = new Thresholds { AngularDeg = 10.0, Translation = 0.2, Name = "T2" } },
                new WelcomeMessage { Protocol = "1.0", User = "u1", Scene = scene,
                                     Thresholds = new Thresholds { AngularDeg = 15.0, Translation = 1.2, Name = "T2",
                                                                   TranslationRule = Thresholds.TwoSided } },
                new TaskMessage { Object = "V1", Target = new Vec3(1.2, 0.8, 0.0), Move = 3 },
                new PlanMessage { Phase = "pick", Object = "V1", Prop = "R1", PhysicalTarget = new Vec3(0.5, 0.25, 0),
                                  VirtualTarget = new Vec3(0.75, 0.3, 0), OriginReal = new Vec3(1.9, 0.1, 0),
                                  OriginVirtual = new Vec3(1.9, 0.1, 0), Reset = true, ResetPoint = new Vec3(1.9, 0.1, 0),
                                  WarpOriginReal = new Vec3(1.9, 0.1, 0), WarpOriginVirtual = new Vec3(1.9, 0.1, 0) },
                new PlanMessage { Phase = "place", Object = "V1", Prop = "R1", PhysicalTarget = new Vec3(1.5, 0.5, 0),
                                  VirtualTarget = new Vec3(1.5, 0.8, 0), OriginReal = new Vec3(0.5, 0.25, 0),
                                  OriginVirtual = new Vec3(0.75, 0.3, 0), Reset = false, ResetPoint = new Vec3(1.9, 0.1, 0) },
                new OffsetMessage { Seq = 7, Offset = new Vec3(0.01, -0.02, 0), VirtualHand = new Vec3(0.11, 0.18, 0.3) },
                new ResetPromptMessage { ResetPoint = new Vec3(1.9, 0.1, 0) },
                new ResetClearMessage(),
                state,
                SessionDone("P07"),
                SessionDone(null),
                new ErrorMessage { Code = "busy", Message = "user u1 is reaching, not idle" },
            };
        }

        /// <summary>A session_done for two users (<paramref name="participant"/> may be null: none given).</summary>
        internal static SessionDoneMessage SessionDone(string participant)
        {
            var done = new SessionDoneMessage { Participant = participant, EndedAt = "2026-12-16T18:04:05+00:00",
                                                CompletionTimeS = 312.25, ResetRate = 0.2 };
            done.Users["u1"] = new UserFigures { Moves = 9, Redirections = 18, Resets = 4, ResetRate = 4.0 / 18.0,
                                                 HandDistanceM = 21.5 };
            done.Users["u2"] = new UserFigures { Moves = 8, Redirections = 16, Resets = 3, ResetRate = 0.1875,
                                                 HandDistanceM = 19.0 };
            return done;
        }

        private const string Welcome = "{\"type\":\"welcome\",\"protocol\":\"1.0\",\"user\":\"u1\",\"scene\":{}," +
                                       "\"thresholds\":{\"angular_deg\":15.0,\"translation\":1.2,\"name\":\"T2\"";

        [Test]
        public void EveryMessageReadsBackAsWritten()
        {
            foreach (Message m in Samples())
            {
                string text = m.ToJson();
                Message back = Protocol.Parse(text);
                Assert.AreEqual(m.GetType(), back.GetType(), "the type of " + m.Type);
                Assert.AreEqual(text, back.ToJson(), "round trip of " + m.Type);
            }
        }

        [Test]
        public void TheSamplesCoverEveryMessageTypeOfBothDirections()
        {
            var client = new HashSet<string>();
            var server = new HashSet<string>();
            foreach (Message m in Samples())
                (m.FromClient ? client : server).Add(m.Type);
            Assert.IsTrue(client.SetEquals(Protocol.ClientToServer), "client → server: " + string.Join(", ", client));
            Assert.IsTrue(server.SetEquals(Protocol.ServerToClient), "server → client: " + string.Join(", ", server));
        }

        [Test]
        public void ServerFramesMayGainFields()
        {
            var plan = (PlanMessage)Protocol.Parse(
                "{\"type\":\"plan\",\"phase\":\"place\",\"object\":\"V1\",\"prop\":\"R1\"," +
                "\"physical_target\":[1,0,0],\"virtual_target\":[1,0.2,0],\"origin_real\":[0,0,0],\"origin_virtual\":[0.1,0,0]," +
                "\"reset\":false,\"reset_point\":[2,0,0],\"new_field\":{\"x\":1}}");
            Assert.AreEqual("place", plan.Phase);
            Assert.IsFalse(plan.IsPick);
            Assert.AreEqual(new Vec3(1, 0.2, 0), plan.VirtualTarget);
            Assert.IsFalse(plan.WarpOriginReal.HasValue, "an older server's plan: no warp origin");
            Assert.IsFalse(plan.ToJson().Contains("warp_origin_real"));
            Assert.IsFalse(plan.ToJson().Contains("new_field"));
        }

        [Test]
        public void APlanWithANullWarpOriginReadsAsOneWithout()
        {
            var plan = (PlanMessage)Protocol.Parse(
                "{\"type\":\"plan\",\"phase\":\"pick\",\"object\":\"V1\",\"prop\":\"R1\"," +
                "\"physical_target\":[1,0,0],\"virtual_target\":[1,0.2,0],\"origin_real\":[0,0,0],\"origin_virtual\":[0.1,0,0]," +
                "\"reset\":false,\"reset_point\":[2,0,0],\"warp_origin_real\":null,\"warp_origin_virtual\":null}");
            Assert.IsFalse(plan.WarpOriginReal.HasValue);
            Assert.IsFalse(plan.WarpOriginVirtual.HasValue);
        }

        [Test]
        public void ASessionDoneReadsAsTheServerWritesIt()
        {
            // as pydantic writes it: participant null, whole numbers of the float fields as 0.0
            var done = (SessionDoneMessage)Protocol.Parse(
                "{\"type\":\"session_done\",\"participant\":null,\"ended_at\":\"2026-12-16T18:04:05+00:00\"," +
                "\"completion_time_s\":12,\"reset_rate\":0.0,\"users\":{\"u1\":{\"moves\":2,\"redirections\":4," +
                "\"resets\":0,\"reset_rate\":0.0,\"hand_distance_m\":3.25,\"later_field\":1}},\"later\":true}");
            Assert.IsNull(done.Participant);
            Assert.AreEqual(12.0, done.CompletionTimeS, 0.0);
            Assert.AreEqual(2L, done.Users["u1"].Moves);
            Assert.AreEqual(4L, done.Users["u1"].Redirections);
            Assert.AreEqual(3.25, done.Users["u1"].HandDistanceM, 0.0);
            Assert.AreEqual(new DateTimeOffset(2026, 12, 16, 18, 4, 5, TimeSpan.Zero), done.EndedAtUtc.Value);
            Assert.IsFalse(done.ToJson().Contains("participant"), "no participant: left out");
            Assert.IsFalse(done.ToJson().Contains("later"));
        }

        [TestCase("{\"type\":\"session_done\",\"ended_at\":\"x\",\"completion_time_s\":1,\"reset_rate\":0}")]
        [TestCase("{\"type\":\"session_done\",\"ended_at\":\"x\",\"completion_time_s\":1,\"reset_rate\":0," +
                  "\"users\":{\"u1\":{\"moves\":1.5,\"redirections\":2,\"resets\":0,\"reset_rate\":0,\"hand_distance_m\":1}}}")]
        [TestCase("{\"type\":\"session_done\",\"ended_at\":\"x\",\"completion_time_s\":1,\"reset_rate\":0," +
                  "\"users\":{\"u1\":{\"moves\":1,\"redirections\":2,\"resets\":0,\"reset_rate\":0}}}")]
        [TestCase("{\"type\":\"session_done\",\"ended_at\":5,\"completion_time_s\":1,\"reset_rate\":0,\"users\":{}}")]
        public void AMalformedSessionDoneIsRefused(string frame)
        {
            Assert.Throws<ProtocolException>(() => Protocol.Parse(frame));
        }

        [Test]
        public void TheClientSaysTheSessionIsOverOncePerEnding()
        {
            using (var client = new Client("ws://127.0.0.1:9/ws", "u1", "t0k3n"))
            {
                var heard = new List<SessionDoneMessage>();
                client.SessionDone += heard.Add;
                Assert.IsNull(client.Done);
                client.Handle(SessionDone("P07"));
                client.Handle(SessionDone("P07"));  // sent again on a reconnection: the same ending
                Assert.AreEqual(1, heard.Count);
                Assert.AreEqual("P07", client.Done.Participant);
                Assert.AreEqual(0.2, client.Done.ResetRate, 0.0);
                client.Handle(SessionDone("P08"));  // another session's ending
                Assert.AreEqual(2, heard.Count);
                Assert.AreEqual("P08", heard[1].Participant);
            }
        }

        [Test]
        public void AnUnknownTypeParsesAsUnknownMessage()
        {
            Assert.IsInstanceOf<UnknownMessage>(Protocol.Parse("{\"type\":\"later_type\",\"a\":1}"));
        }

        [Test]
        public void AMissingFieldIsRefused()
        {
            Assert.Throws<ProtocolException>(() => Protocol.Parse("{\"type\":\"offset\",\"seq\":1}"));
        }

        [Test]
        public void NotJsonIsRefused()
        {
            Assert.Throws<ProtocolException>(() => Protocol.Parse("{\"type\":"));
        }

        [Test]
        public void AWelcomeWithoutTranslationRuleIsOneSided()
        {
            var welcome = (WelcomeMessage)Protocol.Parse(Welcome + "}}");
            Assert.AreEqual(Thresholds.OneSided, welcome.Thresholds.TranslationRule);
            Assert.AreEqual(15.0, welcome.Thresholds.AngularDeg, 0.0);
            Assert.AreEqual(1.2, welcome.Thresholds.Translation, 0.0);
            Assert.AreEqual("T2", welcome.Thresholds.Name);
        }

        [TestCase("one-sided")]
        [TestCase("two-sided")]
        public void AWelcomeKeepsItsTranslationRule(string rule)
        {
            var welcome = (WelcomeMessage)Protocol.Parse(Welcome + ",\"translation_rule\":\"" + rule + "\"}}");
            Assert.AreEqual(rule, welcome.Thresholds.TranslationRule);
            var back = (WelcomeMessage)Protocol.Parse(welcome.ToJson());
            Assert.AreEqual(rule, back.Thresholds.TranslationRule);
        }

        [TestCase("\"sideways\"")]
        [TestCase("2")]
        public void AnUnknownTranslationRuleIsRefused(string rule)
        {
            Assert.Throws<ProtocolException>(() => Protocol.Parse(Welcome + ",\"translation_rule\":" + rule + "}}"));
        }

        [Test]
        public void TheWelcomesSceneSaysWhereTheUserStarts()
        {
            var welcome = (WelcomeMessage)Samples().Find(m => m is WelcomeMessage);
            SceneUser me = welcome.FindUser("u1");
            Assert.IsNotNull(me);
            Assert.AreEqual(new Vec3(1.9, 0.1, 0), me.ResetPoint);
            Assert.AreEqual(new Vec3(1.9, 0.1, 0), me.StartHand, "no hand in the scene: the reset point");
            Assert.AreEqual(new Vec3(1.0, 0.1, 0), me.RestPoint.Value);
            Assert.IsNull(welcome.FindUser("u9"));
        }

        [Test]
        public void NumbersTheServerWouldRefuseDoNotGoOut()
        {
            Protocol.Validate(new PoseMessage { Seq = 1, T = 0.5, Hand = new Vec3(0.1, 0.2, 0) });
            Assert.Throws<ArgumentException>(() => Protocol.Validate(new PoseMessage { Seq = -1, T = 0, Hand = Vec3.Zero }));
            Assert.Throws<ArgumentException>(() => Protocol.Validate(new PoseMessage { Seq = 1, T = double.NaN, Hand = Vec3.Zero }));
            Assert.Throws<ArgumentException>(() => Protocol.Validate(new PoseMessage { Seq = 1, T = 0, Hand = new Vec3(2e4, 0, 0) }));
            Assert.Throws<ArgumentException>(() => Protocol.Validate(new PlaceMessage { Target = new Vec3(double.PositiveInfinity, 0, 0) }));
            Assert.Throws<ArgumentException>(() => Protocol.Validate(new PlacedMessage { Position = new Vec3(0, double.NaN, 0) }));
        }

        [Test]
        public void AConnectionNotOpenDropsWhatIsSent()
        {
            using (var connection = new Connection(new Uri("ws://127.0.0.1:9/ws"), "u1", "t0k3n"))
            {
                Assert.AreEqual(ConnectionStatus.Idle, connection.Status);
                Assert.IsFalse(connection.IsOpen);
                Assert.IsFalse(connection.Send(new GrabbedMessage()), "nothing stale is queued");
                Assert.Throws<ArgumentException>(() => connection.Send(new HelloMessage { User = "u1", Token = "t" }));
                Assert.Throws<ArgumentException>(() => connection.Send(new ResetClearMessage()));
                Assert.AreEqual(0, connection.Poll());
            }
            using (var client = new Client("ws://127.0.0.1:9/ws", "u1", "t0k3n"))
            {
                Assert.AreEqual(-1L, client.SendPose(new Vec3(0.1, 0.2, 0)));
                Assert.AreEqual(0, client.PosesSent);
                Assert.AreEqual("u1", client.User);
            }
        }

        [Test]
        public void AConnectionNeedsAUserAndAToken()
        {
            Assert.Throws<ArgumentException>(() => new Connection(new Uri("ws://127.0.0.1:9/ws"), "", "t"));
            Assert.Throws<ArgumentException>(() => new Connection(new Uri("ws://127.0.0.1:9/ws"), "u1", null));
        }
    }
}
